"""docs/parameters.md from the nodes' own parameter tables (`Processor.PARAMETERS`).

Run ``python -m wavebias_ros.ros.nodes.parameters_doc > docs/parameters.md`` after changing a
parameter; test_parameters_doc checks the file is up to date.
"""
from .suite import processor_classes


def documented_classes():
    """The suite's processors and the ADCP driver (a source, not part of the suite)."""
    from .adcp_driver_processor import AdcpDriverProcessor
    return [*processor_classes(), AdcpDriverProcessor]


def _value(v):
    if isinstance(v, str):
        return f"`'{v}'`" if v else "`''`"
    if isinstance(v, bool):
        return f'`{str(v).lower()}`'
    return f'`{v}`'


def render():
    lines = ['# Node parameters', '',
             'Generated from the parameter tables in `wavebias_ros/ros/nodes/*_processor.py` by',
             '`python -m wavebias_ros.ros.nodes.parameters_doc > docs/parameters.md` (a test checks it is',
             'current). Set them in a ROS 2 parameters file (`config/*.yaml`: `<node>: ros__parameters:`),',
             'with `--ros-args -p name:=value`, or `--params-file`; a bad value, or a name that is not',
             'listed here, stops the node at start-up with a message naming it. Every node also takes',
             '`use_sim_time` and `input_reliability` (`best_effort`, the sensor-data default, or',
             '`reliable`; docs/interfaces.md, QoS).', '']
    for cls in documented_classes():
        lines += [f'## `{cls.NAME}`', '', '| parameter | default | meaning |', '|---|---|---|']
        for name, p in cls.PARAMETERS.items():
            desc = ' '.join(str(p.description).split()).replace('|', '\\|')
            lines.append(f'| `{name}` | {_value(p.default)} | {desc} |')
        lines.append('')
    return '\n'.join(lines)


if __name__ == '__main__':
    print(render(), end='')
