"""The examples in the public API's docstrings run and print what they say (doctest)."""
import doctest
import importlib

import pytest

MODULES = ['wavebias_ros.pipeline', 'wavebias_ros.dataset', 'wavebias_ros.adcp_instrument',
           'wavebias_ros.beam_geometry']


@pytest.mark.parametrize('name', MODULES)
def test_docstring_examples(name):
    if name == 'wavebias_ros.dataset':
        pytest.importorskip('xarray')
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0, f'{name} has no examples'
    assert result.failed == 0
