"""The ``wavebias`` command line (`main`): one module per sub-command.

Each sub-command module holds a typed function that does the work (``replay(bag, rate=...)``,
``process_one(...)``, ...) and the two adapters the command line needs: ``add_arguments(parser)``
and ``run(args) -> int``, which turns the parsed arguments into that function's call. The
command line is the top floor of the package: it imports the ROS shell (`wavebias_ros.ros`)
and the core; nothing imports it but ``python -m wavebias_ros.cli``.
"""
from .main import COMMANDS, build_parser, main

__all__ = ["COMMANDS", "build_parser", "main"]
