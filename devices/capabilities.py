"""What a board can or cannot do, by name: one enum shared by the drivers that say it and the application that
asks. Its own module, so the application can compare capabilities without loading the board layer."""

from __future__ import annotations

import enum


class Capability(str, enum.Enum):
    """What a board can or cannot do, as BoardInfo.capabilities lists it; compares equal to its name string."""

    STREAM = "stream"
    STORE = "store"
    FACTORY_RESET = "factory_reset"
    RATE_CONTROL = "rate_control"
    APPLIES_CALIBRATION = "applies_calibration"
    OFFSET_REGISTERS = "offset_registers"          # a hard-iron offset in the magnetometer's own registers
    EEPROM = "eeprom"                              # the whole record in an EEPROM beside the chips
    STORES_ON_RECEIPT = "stores_on_receipt"        # the board stores a calibration the moment it arrives
    NO_STAGING = "no_staging"
    NO_FACTORY_RESET = "no_factory_reset"
    SYMMETRIC_SOFT_IRON_ONLY = "symmetric_soft_iron_only"
    NO_DEVIATION_TERMS = "no_deviation_terms"
    HOST_TIMESTAMPS = "host_timestamps"            # samples are stamped by the host, not a device clock
    NO_DIP = "no_dip"                              # the board's calibration says nothing of the field's dip
    KEEPS_IRON_ONLY = "keeps_iron_only"            # only hard and soft iron are kept (no method, date or field)
    NO_DATE = "no_date"                            # the board keeps no date with its calibration

    def __str__(self) -> str:
        return self.value
