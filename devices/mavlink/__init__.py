"""Flight controllers over MAVLink (ArduPilot first), through pymavlink.

- `compass`: how ArduPilot applies its COMPASS_* calibration, its parameter names and its limits.
- `board`: the `mavlink://` board driver (devices.registry opens it).
"""
