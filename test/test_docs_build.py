"""``make docs`` builds the API reference: the Makefile's command (Sphinx with numpydoc,
warnings as errors) into a temporary folder, with a page per public module that shows its
functions and their Examples sections."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _make_docs_command():
    text = (ROOT / 'Makefile').read_text()
    recipe = re.search(r'^docs:.*\n\t(.+)$', text, flags=re.M).group(1)
    assert recipe.startswith('$(PY) -m sphinx ')
    return recipe.split()[1:]          # after $(PY)


def test_make_docs_builds_the_api_reference(tmp_path):
    pytest.importorskip('sphinx')
    pytest.importorskip('numpydoc')
    args = _make_docs_command()
    assert args[-2:] == ['docs/api', 'docs/_build/html']
    out = tmp_path / 'html'
    subprocess.run([sys.executable, *args[:-1], str(out)], cwd=ROOT, check=True, timeout=300)
    pages = {p.stem: p.read_text() for p in out.glob('*.html')}
    for module, names in (('pipeline', ('attitude_correct', 'subtract_bias', 'reference_to_ground')),
                          ('dataset', ('correct_dataset', 'beam_vectors_from_transformation')),
                          ('adcp_instrument', ('StreamDecoder', 'instrument_to_enu', 'bottom_track_velocity'))):
        page = pages[module]
        for name in names:
            assert f'wavebias_ros.{module}.{name}' in page, (module, name)
        assert 'Examples' in page
    assert 'tutorial_signature.md' in pages['index']
