"""Tools over a running graph or many bags: the terminal monitor's model (`monitor`), the
Foxglove WebSocket bridge (`bridge`, with `subprotocol_shim` for the protocol's older name)
and fleet reprocessing (`fleet`). Imports the core,
`wire`, `bag` and `nodes`; the command line (`wavebias_ros.cli`) drives them."""
