# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: venv test demo bench docs clean

$(VENV)/.installed: requirements.txt requirements-test.txt setup.py setup.cfg
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --disable-pip-version-check -r requirements.txt -r requirements-test.txt
	# the independent reader of the instrument tests (dolfyn inside mhkit, numpy 2): without the
	# 700 MB of mhkit's other dependencies, which mhkit.dolfyn does not use
	$(PIP) install -q --disable-pip-version-check --no-deps mhkit==1.1.2
	$(PIP) install -q --disable-pip-version-check --no-deps -e .
	touch $@

venv: $(VENV)/.installed

test: venv
	$(PY) -m pytest -q -ra test

demo: venv
	$(PY) -m wavebias_ros.cli demo

bench: venv
	$(PY) bench/model_speed.py

# the API reference (Sphinx + numpydoc, requirements-test.txt) into docs/_build/html; warnings fail it
docs: venv
	$(PY) -m sphinx -W --keep-going -q -b html docs/api docs/_build/html

clean:
	rm -rf $(VENV) build *.egg-info docs/_build
