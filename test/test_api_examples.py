"""The examples in the public API's docstrings run and print what they say (doctest)."""
import doctest
import importlib

import pytest

MODULES = ['wavebias_ros.pipeline', 'wavebias_ros.dataset', 'wavebias_ros.adcp_instrument',
           'wavebias_ros.beam_geometry', 'wavebias_ros.manoeuvres',
           'wavebias_ros.field_tilt', 'wavebias_ros.adcp_calibration', 'wavebias_ros.gnss_heading',
           'wavebias_ros.attitude_uncertainty', 'wavebias_ros.ahrs_state',
           'wavebias_ros.magnetometer_calibration', 'wavebias_ros.bias_kernels', 'wavebias_ros.platform',
           'wavebias_ros.spectra', 'wavebias_ros.evaluation', 'wavebias_ros.speed_through_water',
           'wavebias_ros.wave_kinematics']


@pytest.mark.parametrize('name', MODULES)
def test_docstring_examples(name):
    if name == 'wavebias_ros.dataset':
        pytest.importorskip('xarray')
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0, f'{name} has no examples'
    assert result.failed == 0


@pytest.mark.parametrize('name', ['wavebias_ros.wave_ahrs.run_batch',
                                  'wavebias_ros.wave_spectrum.estimate_spectrum'])
def test_array_stage_examples(name):
    """The attitude and spectrum from arrays: their docstring examples run (the modules'
    other docstrings are prose)."""
    module, _, func = name.rpartition('.')
    obj = getattr(importlib.import_module(module), func)
    tests = doctest.DocTestFinder().find(obj, name)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert result.attempted > 0 and result.failed == 0
