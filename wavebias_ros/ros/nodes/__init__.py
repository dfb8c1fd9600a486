"""The nodes: the processors (node logic without a graph: `processor` and one
``*_processor`` module per node), the in-process message routing (`router`), the rclpy
shell (`node`: `ProcessorNode`, `Container`, `make_executor`, `spin`), the suite of three
(`suite`: parameters files, ``process_bag``, the live run), the ADCP driver's transports
(`adcp_transport`), the executables (`entry_points`), isolated DDS graphs (`graph`) and
the parameter tables' document (`parameters_doc`). Imports the core, `wire` and `bag`."""
