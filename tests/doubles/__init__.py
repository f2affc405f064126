"""Test doubles: faithful fakes of real hardware, used by the tests, tools/ and bench/ (never by magcal itself).

- `motioncal_board.FakeMotionCalBoard`: a MotionCal-style sketch on a real pseudo-terminal (os.openpty), written
  after the Adafruit_AHRS `calibration` and PJRC `CalibrateSensors` sketches.
- `hid_device.FakeHidDevice`: an in-memory stand-in for hidapi's `hid.device`, with a protocol board behind it.
- `emulator`: builds and runs the C `board_emulator` on a pseudo-terminal.
- `reset_on_open.ResetOnOpen`: a pseudo-terminal board that reboots when the port is opened with DTR high.
- `i2c_chips`: register-level fakes of the I2C sensor chips and a 24Cxx EEPROM behind an smbus2-style bus.
- `ardupilot_vehicle.FakeArduPilotVehicle`: an ArduPilot flight controller speaking MAVLink on a pty, UDP or TCP.
- `ardupilot_log`, `ros2_bag`: DataFlash logs and ROS 2 bags written from a simulated turn.

They live outside the installed packages so that no runtime module can import them; the scripts in tools/ and
bench/ put the repository root on sys.path to find them.
"""
