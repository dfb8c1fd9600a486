"""Executables of the nodes (``ros2 run wavebias_ros ahrs_node --ros-args ...``): the three of the
suite, ``wavebias_suite`` (the three composed in one process) and the ADCP driver. ``--executor single`` (before ``--ros-args``) spins rclpy's
SingleThreadedExecutor instead of the EventsExecutor."""
import sys

from .node import EXECUTORS, ProcessorNode, run_node


def _executor(argv):
    """Take ``--executor KIND`` out of the arguments before ``--ros-args``."""
    argv = list(sys.argv if argv is None else argv)
    end = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    kind = 'events'
    if '--executor' in argv[:end]:
        i = argv.index('--executor')
        if i + 1 >= end or argv[i + 1] not in EXECUTORS:
            print(f'error: --executor takes one of {list(EXECUTORS)}', file=sys.stderr)
            raise SystemExit(2)
        kind = argv[i + 1]
        del argv[i:i + 2]
    return argv, kind


def _run(processor_cls, argv):
    argv, kind = _executor(argv)
    return run_node(lambda: ProcessorNode(processor_cls), argv, executor=kind)


def ahrs_main(argv=None):
    from .ahrs_processor import AhrsProcessor
    return _run(AhrsProcessor, argv)


def spectrum_main(argv=None):
    from .spectrum_processor import SpectrumProcessor
    return _run(SpectrumProcessor, argv)


def correction_main(argv=None):
    from .correction_processor import CorrectionProcessor
    return _run(CorrectionProcessor, argv)


def suite_main(argv=None):
    """``wavebias_suite --ros-args ...``: the three nodes composed in one process (what
    ``wavebias run`` runs), for ``ros2 run`` and launch files."""
    import sys as _sys

    from .processor import ParameterError
    from .suite import run_live
    argv, kind = _executor(argv)
    ros_args = argv[argv.index('--ros-args') + 1:] if '--ros-args' in argv else []
    try:
        run_live(None, ros_args, executor=kind)
    except ParameterError as exc:
        print(f'error: {exc}', file=_sys.stderr)
        return 2
    return 0


def adcp_driver_main(argv=None):
    from .adcp_transport import run_driver
    return run_driver(argv)


if __name__ == '__main__':
    sys.exit({'ahrs_node': ahrs_main, 'spectrum_node': spectrum_main, 'correction_node': correction_main,
              'wavebias_suite': suite_main, 'adcp_driver_node': adcp_driver_main}[sys.argv[1]](sys.argv[1:]))
