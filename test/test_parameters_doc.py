"""docs/parameters.md is generated from the nodes' parameter tables and must be current."""
from pathlib import Path

from wavebias_ros.ros.nodes.parameters_doc import documented_classes, render

DOC = Path(__file__).resolve().parent.parent / 'docs' / 'parameters.md'


def test_parameters_doc_is_current():
    assert DOC.read_text() == render(), \
        'docs/parameters.md is stale: python -m wavebias_ros.ros.nodes.parameters_doc > docs/parameters.md'


def test_every_parameter_has_a_row_and_a_description():
    text = DOC.read_text()
    for cls in documented_classes():
        for name, p in cls.PARAMETERS.items():
            assert f'| `{name}` |' in text
            assert len(str(p.description).split()) >= 3, f'{cls.NAME}.{name} has no real description'
