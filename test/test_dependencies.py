"""The dependencies written down are the ones imported: requirements.txt, setup.py's
install_requires, package.xml and the README's colcon line agree with the package's imports
(read with ``ast``, inside functions too); what only the tests import (mcap, filterpy) is in
requirements-test.txt, not in the runtime lists."""
import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / 'wavebias_ros'

# import name -> distribution name
DISTRIBUTION = {'yaml': 'pyyaml', 'foxglove': 'foxglove-sdk'}
# from the ROS wheels (requirements.txt) or the distribution (package.xml exec_depend)
ROS = {'rclpy', 'rcl_interfaces', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'nav_msgs',
       'diagnostic_msgs', 'rosgraph_msgs', 'builtin_interfaces', 'ament_index_python',
       'launch', 'launch_ros'}
# imported only by the optional dask form of the fleet (setup.py extra 'cluster') and the
# xarray adapter (extra 'xarray')
EXTRAS = {'dask', 'distributed', 'fsspec', 'xarray'}
# rosdep keys of package.xml for the distributions that have one
ROSDEP = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'matplotlib': 'python3-matplotlib',
          'pyyaml': 'python3-yaml', 'rich': 'python3-rich'}


def _imported(paths):
    names = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(a.name.split('.')[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split('.')[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != 'wavebias_ros'}


def _runtime():
    imported = _imported(list(PKG.rglob('*.py')) + list((ROOT / 'launch').glob('*.py')))
    return imported


def _requirements(name):
    out = set()
    for line in (ROOT / name).read_text().splitlines():
        line = line.split('#')[0].strip()
        if line:
            out.add(re.split(r'[<>=\[ ;]', line)[0].lower())
    return out


def _install_requires():
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'install_requires':
            return {re.split(r'[<>=\[ ;]', ast.literal_eval(e))[0].lower() for e in node.value.elts} - {'setuptools'}
    raise AssertionError('no install_requires in setup.py')


def _third_party():
    imported = _runtime()
    return {DISTRIBUTION.get(n, n) for n in imported - ROS - EXTRAS}


def test_requirements_txt_is_what_the_package_imports():
    reqs = _requirements('requirements.txt')
    ros_wheels = {r for r in reqs if r.startswith('ros-jazzy-')}
    assert reqs - ros_wheels == _third_party()


def test_install_requires_is_what_the_package_imports():
    assert _install_requires() == _third_party()


def test_package_xml_names_every_runtime_dependency():
    text = (ROOT / 'package.xml').read_text()
    exec_depends = set(re.findall(r'<exec_depend>([^<]+)</exec_depend>', text))
    for dist in _third_party():
        if dist in ROSDEP:
            assert ROSDEP[dist] in exec_depends, dist
        else:   # no rosdep key: named in the pip comment, and in the README's colcon line
            assert re.search(rf'<!--[^>]*\b{re.escape(dist)}\b[^>]*-->', text), dist
    for ros_pkg in _runtime() & ROS:
        assert ros_pkg in exec_depends, ros_pkg


def test_readme_colcon_line_installs_what_rosdep_cannot():
    text = (ROOT / 'README.md').read_text()
    line = next(s for s in text.splitlines() if 'rosdep install' in s and 'pip install' in s)
    pip = set(line.split('pip install', 1)[1].split('#')[0].split())
    assert pip == _third_party() - set(ROSDEP)


def test_extras_are_setup_py_extras():
    text = (ROOT / 'setup.py').read_text()
    for name in EXTRAS - {'distributed'}:
        assert re.search(rf"'{name}[\[>=]", text), name


def test_oracles_are_test_requirements_only():
    runtime = _runtime()
    tests = _requirements('requirements-test.txt')
    for oracle in ('mcap', 'filterpy'):
        assert oracle not in runtime, f'{oracle} is imported by the package'
        assert oracle in tests
        assert oracle not in _requirements('requirements.txt') and oracle not in _install_requires()
    assert 'filterpy' not in (ROOT / 'README.md').read_text().split('## Installing')[0] + \
        (ROOT / 'README.md').read_text().split('## Layout')[1]
