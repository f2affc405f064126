"""24Cxx I2C EEPROMs holding the calibration record in the protocol's two-slot layout.

Datasheet facts (Microchip 24xx02, Atmel AT24C): a page write sends the word address and up to one page of
data (8 bytes on 24C02); past the page end the address wraps to the page start, overwriting. After the STOP
the chip programs the page for up to tWR = 5 ms and does not acknowledge its address meanwhile
("acknowledge polling"). Sequential reads cross pages freely. 24C32 and larger take a two-byte word address.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from devices.errors import DeviceError

from firmware_protocol import storage

from .bus import I2CError


class EepromError(DeviceError):
    """The EEPROM stayed busy, vanished, or read back something else than was written."""


@dataclass(frozen=True)
class EepromType:
    name: str
    size: int
    page_size: int
    address_bytes: int
    write_cycle_s: float = 0.005


EEPROM_TYPES = {
    "24c02": EepromType("24C02", 256, 8, 1),
    "24c04": EepromType("24C04", 512, 16, 1),    # only the first 256 bytes (its lower block) are used
    "24c32": EepromType("24C32", 4096, 32, 2),
    "24c64": EepromType("24C64", 8192, 32, 2),
    "24c256": EepromType("24C256", 32768, 64, 2),
}


class Eeprom24C:
    """Byte-addressed reads and page-aligned writes with acknowledge polling."""

    def __init__(self, bus, address=0x50, kind="24c02", clock=time.monotonic, sleep=time.sleep):
        self.bus = bus
        self.address = address
        self.type = EEPROM_TYPES[kind] if isinstance(kind, str) else kind
        self.clock = clock
        self.sleep = sleep

    def __repr__(self):
        return f"{self.type.name} EEPROM at 0x{self.address:02X}"

    def _pointer(self, offset):
        return offset.to_bytes(self.type.address_bytes, "big")

    def read(self, offset, length):
        if offset < 0 or offset + length > self.type.size:
            raise EepromError(f"{self} has {self.type.size} bytes; cannot read {length} at {offset}.")
        return self.bus.read(self.address, self._pointer(offset), length)

    def write(self, offset, data):
        """Write `data` page by page, waiting out each write cycle."""
        data = bytes(data)
        if offset < 0 or offset + len(data) > self.type.size:
            raise EepromError(f"{self} has {self.type.size} bytes; cannot write {len(data)} at {offset}.")
        page = self.type.page_size
        position = 0
        while position < len(data):
            start = offset + position
            chunk = data[position:position + page - start % page]  # never cross a page: it would wrap
            self.bus.write(self.address, self._pointer(start), chunk)
            self.wait_ready(start)
            position += len(chunk)

    def wait_ready(self, offset=0):
        """Acknowledge polling: re-address the chip until it answers again (the write cycle is over)."""
        deadline = self.clock() + 20 * self.type.write_cycle_s
        while True:
            try:
                self.bus.write(self.address, self._pointer(offset), b"")
                return
            except I2CError:
                if self.clock() > deadline:
                    raise EepromError(
                        f"{self} did not answer within {20 * self.type.write_cycle_s * 1000:.0f} ms after a write; "
                        f"the chip may be write-protected, unpowered or not an EEPROM."
                    ) from None
                self.sleep(self.type.write_cycle_s / 10)


class EepromCalibrationStore:
    """The two 100-byte slots (at 0 and 128) with firmware_protocol.storage doing the slot logic."""

    def __init__(self, eeprom: Eeprom24C):
        self.eeprom = eeprom

    def read_slots(self) -> tuple[bytes, bytes]:
        first, second = (self.eeprom.read(a, storage.SLOT_SIZE) for a in storage.EEPROM_SLOT_ADDRESSES)
        return first, second

    def stored(self):
        """(record, slot index, generation) of the record in force, or (None, None, 0)."""
        return storage.read_slots(*self.read_slots())

    def looks_like_ours(self):
        """True when each slot is blank (erased 0xFF) or at least one holds a valid magcal slot."""
        slots = self.read_slots()
        blank = all(slot == storage.ERASED_SLOT for slot in slots)
        return blank or any(storage.parse_slot(slot) is not None for slot in slots)

    def commit(self, record):
        index, slot = storage.plan_commit(*self.read_slots(), record)
        address = storage.EEPROM_SLOT_ADDRESSES[index]
        before = self.eeprom.read(address, storage.SLOT_SIZE)
        # SPEC.md §11: the generation reads "erased" until the very last write, so a torn slot is never valid.
        self.eeprom.write(address, b"\xff" * 4)
        self.eeprom.write(address + 4, slot[4:])
        self.eeprom.write(address, slot[:4])
        held = self.eeprom.read(address, storage.SLOT_SIZE)
        if held != slot:
            if held != before:
                self.invalidate(index)  # SPEC.md §11 step 5: a refused commit must never become active later
            # A write-protected part acknowledges every byte but programs none (Microchip 24xx02 datasheet, WP pin):
            # nothing changed is not the same fault as a few wrong bytes.
            if held == before:
                raise EepromError(f"{self} acknowledged the write but kept its old bytes: it is write-protected "
                                  "(its WP pin is tied high on many boards) or not the type named.")
            raise EepromError(f"{self} read back different bytes after writing slot {index}; the type named may be "
                              "wrong (its address width) or the chip worn out.")
        return index

    def invalidate(self, index):
        """Mark a slot erased (generation 0xFFFFFFFF) so a refused commit never comes back at boot."""
        self.eeprom.write(storage.EEPROM_SLOT_ADDRESSES[index], b"\xff" * 4)

    def erase(self):
        # SPEC.md §11 "Factory reset": the slot not in force first, so a power cut never brings back an older record.
        for index in storage.factory_reset_order(*self.read_slots()):
            self.eeprom.write(storage.EEPROM_SLOT_ADDRESSES[index], storage.ERASED_SLOT)
