"""Sensor chips read directly over I2C by the host: MPU-9250 / MPU-9255 (+AK8963), ICM-20948 (+AK09916), BNO055,
LSM6DSOX / LSM6DS33 / LSM6DS3TR-C with a LIS3MDL or LIS2MDL, and a 24Cxx EEPROM (its type named) for the
calibration record.

    from devices.i2c import open_i2c_board, scan
    scan(1)                                   # [(0x0C, "ak8963"), (0x68, "mpu9250")]
    board = open_i2c_board(1, chip="mpu9250", profile="x=-y,y=x,z=z")

The tests drive the same drivers through register-level fakes of the chips (in the repository's tests/).
"""

from .axes import AxisMapError, parse_axis_map
from .board import I2CBoard, open_i2c_board, scan
from .bus import I2CError
from .eeprom import Eeprom24C, EepromError
from .profiles import BoardProfile, known_chip_names
from .registers import ChipMismatch

__all__ = [
    "AxisMapError", "BoardProfile", "ChipMismatch", "Eeprom24C", "EepromError", "I2CBoard", "I2CError",
    "known_chip_names", "open_i2c_board", "parse_axis_map", "scan",
]  # fmt: skip
