"""See the flight while it happens: Foxglove-native messages of each tick
(:mod:`flightctl.live.scene`), served live over the Foxglove SDK's WebSocket server
(:mod:`flightctl.live.server`) and written into the flight log with the same channels."""
