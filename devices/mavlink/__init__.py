"""Flight controllers over MAVLink (ArduPilot and PX4), through pymavlink.

- `link`: what both autopilots share: HEARTBEAT, the parameter protocol (C-cast and bytewise), commands, the armed
  check before writing, verified writes and their undo;
- `board`: the `mavlink://` backend, the stream of a compass and its IMU (`StreamingBoard`) and ArduPilot's board;
- `px4_board`: PX4's board;
- `cadence`: each compass value once, at its own time, out of messages that repeat it;
- `compass`, `px4_compass`: how each autopilot applies its calibration, its parameter names and limits;
- `rotations`, `orientation`: the autopilots' rotation tables, and the compass's mounting seen from a turn.
"""
