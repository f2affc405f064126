"""The Board for sensor chips read directly over I2C by the host (Raspberry Pi and the like).

The host polls the chips' data-ready flags on a timer, timestamps each sample with its own monotonic clock,
converts counts to SI units and maps chip axes to the body frame with the board profile. The calibration is
kept in the magnetometer's offset registers (BNO055, LIS2MDL: hard iron only, volatile) and/or in a 24Cxx
EEPROM in the protocol's two-slot layout (the whole 92-byte record, power-safe). Samples are always the raw
measurement: where a chip subtracts its offset registers, the driver adds them back.
"""

from __future__ import annotations

import collections
import dataclasses
import glob
import threading
from collections.abc import Callable, Iterable
from typing import Any

from devices.axes import parse_axes
from devices.board import Backend, Board, BoardInfo, Capability, Detected, Found, Sample
from devices.clock import Clock, SystemClock
from devices.errors import AddressError, BoardRejected, DeviceDisconnected, DeviceError
from firmware_protocol.errors import ErrorCode
from firmware_protocol.record import CalibrationRecord, RecordError

from .axes import apply, transpose
from .bus import PI_CLOCK_STRETCH_REMEDY, I2CBus, I2CError, adapter_name, open_bus
from .eeprom import EEPROM_TYPES, Eeprom24C, EepromCalibrationStore, EepromError
from .profiles import BUILT_IN_MAG, IMU_CHIPS, MAG_CHIPS, SEPARATE_MAGS, BoardProfile, parse_chip
from .registers import ChipMismatch

QUEUE_LIMIT = 100_000  # samples kept for a reader that falls behind (about 15 minutes at 100 Hz)
_IDENTITY_SOFT = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


class I2CBoard(Board):
    def __init__(self, bus: I2CBus, imu: Any, mag: Any, profile: BoardProfile,
                 store: EepromCalibrationStore | None = None, clock: Clock | None = None,
                 background: bool | None = None, owns_bus: bool = False, storage_note: str = ""):
        self.bus = bus
        self.imu = imu
        self.mag = mag
        self.profile = profile
        self.store = store
        self.clock = clock or SystemClock()
        self.background = (clock is None) if background is None else background
        self._owns_bus = owns_bus
        self._storage_note = storage_note
        self._offsets = mag if getattr(mag, "HAS_OFFSETS", False) else None
        self._lock = threading.RLock()
        self._ready = threading.Condition()
        self._queue: collections.deque[Sample] = collections.deque()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: DeviceError | None = None
        self._streaming = False
        self._closed = False
        self._pending_mag = None
        self._last_t: float | None = None
        self._dropped = 0
        self._rate = imu.NATIVE_RATE_HZ
        self._staged: CalibrationRecord | None = None
        self._committed_here = False
        self._active = CalibrationRecord.identity()
        if store is not None:
            record = store.stored()[0]
            self._active = record if record is not None else CalibrationRecord.identity()
            if self._offsets is not None:
                self._sync_offset_registers(self._active)  # the EEPROM is the truth; chip registers are volatile
        self.info = self._make_info()

    # --- identity ---

    def _make_info(self):
        names = self.imu.part_name if self.mag is self.imu else f"{self.imu.part_name} + {self.mag.NAME}"
        capabilities = [Capability.STREAM]
        storage = []
        if self._offsets is not None:
            capabilities.append(Capability.OFFSET_REGISTERS)
            storage.append(f"{self.mag.NAME} offset registers (hard iron, volatile)")
        if self.store is not None:
            capabilities.append(Capability.EEPROM)
            storage.append(f"EEPROM {self.store.eeprom.type.name} at 0x{self.store.eeprom.address:02X}")
        if self._offsets is not None or self.store is not None:
            capabilities.append(Capability.FACTORY_RESET)
        return BoardInfo(
            name=f"{names} on {self.bus.name} at 0x{self.imu.address:02X}",
            kind="i2c",
            uid=f"{self.bus.name}:{self.imu.KEY}@0x{self.imu.address:02X}",
            sensors=("accel", "gyro", "mag"),
            rates_hz={"accel": self._rate, "gyro": self._rate,
                      "mag": getattr(self.mag, "MAG_RATE_HZ", getattr(self.mag, "RATE_HZ", 0.0))},
            can_store=self.store is not None,
            capabilities=tuple(capabilities),
            storage="; ".join(storage),
        )

    def identify(self) -> BoardInfo:
        with self._lock:
            self.imu.check_identity()
            if self.mag is not self.imu:
                self.mag.check_identity()
        return self.info

    # --- streaming ---

    default_rate_hz: float | None = None  # used by start_stream(None); open_i2c_board(rate=...) sets it

    def _start_stream(self, rate_hz: float | None) -> None:
        if rate_hz is None:
            rate_hz = self.default_rate_hz
        if rate_hz is not None and not rate_hz > 0:
            raise DeviceError(f"Sample rate must be positive, got {rate_hz}.")
        self.stop_stream()
        with self._lock:
            self._rate = self.imu.configure(rate_hz)
            mag_rate = self.mag.configure() if self.mag is not self.imu else getattr(self.mag, "MAG_RATE_HZ", None)
            # A data-ready flag may still be up from before the stream (setup, an earlier stream): consume it,
            # so the first sample is one converted at the new settings.
            self.imu.read_imu()
            self.mag.read_mag()
        self.info.rates_hz = {"accel": self._rate, "gyro": self._rate, "mag": mag_rate or 0.0}
        # Poll twice per sample period so none is missed; the BNO055 has no data-ready flag: once per period.
        self._period = 1.0 / (self._rate if self.mag is self.imu else 2.0 * self._rate)
        self._t0 = self._next_poll = self.clock.monotonic()
        self._pending_mag = None
        self._last_t = None
        self._queue.clear()
        self._error = None
        self._streaming = True
        if self.background:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="i2c-poll", daemon=True)
            self._thread.start()

    def _poll_once(self):
        with self._lock:
            imu = self.imu.read_imu()
            mag = self.mag.read_mag()
        now = self.clock.monotonic()
        if mag is not None:
            self._pending_mag = apply(self.profile.mag, mag)
        if imu is None:
            return None
        t = now - self._t0
        if self._last_t is not None:
            self._dropped += max(0, round((t - self._last_t) * self._rate) - 1)
        self._last_t = t
        sample = Sample(t=t, accel=apply(self.profile.imu, imu[0]), gyro=apply(self.profile.imu, imu[1]),
                        mag=self._pending_mag)  # fmt: skip
        self._pending_mag = None
        return sample

    def _run(self):
        due = self.clock.monotonic()
        while not self._stop.is_set():
            try:
                sample = self._poll_once()
            except DeviceError as exc:
                with self._ready:
                    self._error = exc
                    self._ready.notify_all()
                return
            if sample is not None:
                with self._ready:
                    if len(self._queue) >= QUEUE_LIMIT:
                        self._queue.popleft()
                        self._dropped += 1
                    self._queue.append(sample)
                    self._ready.notify_all()
            due += self._period
            delay = due - self.clock.monotonic()
            if delay < -self._period:  # fell behind (a slow bus or a busy machine): do not try to catch up
                due = self.clock.monotonic()
            self._stop.wait(max(0.0, delay))

    def _read_samples(self, timeout: float) -> list[Sample]:
        if not self._streaming:
            raise DeviceError(f"{self.info.name} is not streaming: call start_stream() first.")
        if self.background:
            with self._ready:
                self._ready.wait_for(lambda: self._queue or self._error is not None, timeout)
                samples = list(self._queue)
                self._queue.clear()
                if self._error is not None and not samples:
                    raise DeviceDisconnected(f"{self.info.name} stopped answering: {self._error}")
            return samples
        # Inline polling (injected clock): poll on the timer's ticks, sleeping in between, until a sample comes.
        deadline = self.clock.monotonic() + timeout
        while True:
            wait = self._next_poll - self.clock.monotonic()
            if wait > 0:
                if self.clock.monotonic() + wait > deadline:
                    self.clock.sleep(max(0.0, deadline - self.clock.monotonic()))
                    return []
                self.clock.sleep(wait)
            self._next_poll += self._period
            if self._next_poll < self.clock.monotonic():  # the caller was away: poll now, do not burst
                self._next_poll = self.clock.monotonic() + self._period
            try:
                sample = self._poll_once()
            except DeviceError as exc:
                raise DeviceDisconnected(f"{self.info.name} stopped answering: {exc}") from None
            if sample is not None:
                return [sample]

    def _stop_stream(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=2.0)
            self._thread = None

    @property
    def dropped_samples(self) -> int:
        """IMU samples missed between polls (from timestamp gaps) plus magnetometer overruns the chip flagged."""
        return self._dropped + getattr(self.mag, "overruns", 0)

    # --- calibration ---

    def _require_storage(self):
        if self.store is None and self._offsets is None:
            raise DeviceError(
                f"{self.info.name} cannot store a calibration: its magnetometer has no offset registers and "
                f"there is no EEPROM{self._storage_note}; keep the calibration on the host instead."
            )

    def _offset_chip(self) -> Any:
        """The magnetometer whose offset registers hold the hard iron (callers have checked there is one)."""
        if self._offsets is None:
            raise DeviceError(f"{self.info.name} has no magnetometer offset registers.")
        return self._offsets

    def _chip_offsets(self, record):
        return apply(transpose(self.profile.mag), record.hard_iron_uT)

    def _field_for_chip(self, record):
        return record.field_uT if self.mag.KEY == "bno055" else None

    def _sync_offset_registers(self, record):
        offsets, field = self._chip_offsets(record), self._field_for_chip(record)
        with self._lock:
            current, current_field = self._offset_chip().read_offsets()
            step = self._offset_chip().OFFSET_UT_PER_LSB
            same = all(abs(a - b) <= step / 2 for a, b in zip(current, offsets))
            if field is not None and abs(field - current_field) > step / 2:
                same = False
            if not same:
                self._offset_chip().write_offsets(offsets, field)

    def _get_calibration(self, which: str) -> CalibrationRecord | None:
        self._require_storage()
        if which == "staged":
            return self._staged
        if which == "stored":
            if self.store is None:
                return None  # offset registers do not survive a power cycle
            with self._lock:
                try:
                    return self.store.stored()[0]
                except DeviceError as exc:
                    raise DeviceError(f"Reading the stored calibration failed: {exc}") from None
        if self.store is not None:
            return self._active
        return self._record_from_registers()

    def _record_from_registers(self):
        with self._lock:
            offsets, field = self._offset_chip().read_offsets()
        hard = apply(self.profile.mag, offsets)
        if self._committed_here:
            # What this session committed, with the hard iron (and field) as the chip really holds them.
            return dataclasses.replace(self._active, hard_iron_uT=hard,
                                       field_uT=self._active.field_uT if field is None else field)  # fmt: skip
        if all(v == 0 for v in offsets) and not field:
            return CalibrationRecord.identity()
        return CalibrationRecord(method=255, hard_iron_uT=hard, field_uT=field or 0.0)

    def _set_calibration(self, record: CalibrationRecord) -> None:
        self._require_storage()
        try:
            record.validate()
        except RecordError as exc:
            raise BoardRejected(str(exc), code=exc.error_code) from None
        if self.store is None:
            soft_ok = all(abs(a - b) <= 1e-6 for a, b in zip(record.soft_iron, _IDENTITY_SOFT))
            if not soft_ok or any(record.deviation_deg):
                raise BoardRejected(
                    f"{self.info.name} keeps only a hard-iron offset (in the {self.mag.NAME}'s offset registers) and "
                    f"has no EEPROM; this calibration also has a soft-iron matrix or deviation coefficients, so "
                    f"keep it on the host or fit a hard-iron-only calibration.",
                    code=ErrorCode.OUT_OF_RANGE,
                )
        if self._offsets is not None:
            try:
                self._offset_chip().check_offsets(self._chip_offsets(record), self._field_for_chip(record))
            except DeviceError as exc:
                raise BoardRejected(str(exc), code=ErrorCode.OUT_OF_RANGE) from None
        self._staged = record

    def commit(self) -> None:
        self._require_storage()
        if self._staged is None:
            raise BoardRejected("Nothing is staged to commit: call set_calibration() first.",
                                code=ErrorCode.NOTHING_STAGED)  # fmt: skip
        record = self._staged
        with self._lock:
            slot = None
            if self.store is not None:
                try:
                    slot = self.store.commit(record)
                except (EepromError, I2CError) as exc:
                    raise BoardRejected(
                        f"Storing the calibration failed ({exc}); the previously stored calibration stays in force.",
                        code=ErrorCode.STORAGE_FAILURE,
                    ) from None
            if self._offsets is not None:
                try:
                    self._offset_chip().write_offsets(self._chip_offsets(record), self._field_for_chip(record))
                    self._check_offsets_read_back(record)
                except BoardRejected:
                    # SPEC.md §11 step 5: a refused commit must not come back at the next boot
                    if slot is not None and self.store is not None:
                        self.store.invalidate(slot)
                    raise
        # In force is what the chip and the EEPROM hold: the record's floats as binary32.
        self._active = CalibrationRecord.unpack(record.pack(), validate=False)
        self._committed_here = True
        self._staged = None

    def _check_offsets_read_back(self, record):
        offsets, _ = self._offset_chip().read_offsets()
        step = self._offset_chip().OFFSET_UT_PER_LSB
        wanted = self._chip_offsets(record)
        if any(abs(a - b) > step / 2 + 1e-9 for a, b in zip(offsets, wanted)):
            raise BoardRejected(
                f"The {self.mag.NAME} offset registers read back {offsets} µT instead of {wanted} µT; "
                f"the chip did not take the calibration.",
                code=ErrorCode.STORAGE_FAILURE,
            )

    def revert(self) -> None:
        self._require_storage()
        self._staged = None

    def factory_reset(self) -> None:
        self._require_storage()
        identity = CalibrationRecord.identity()
        with self._lock:
            if self.store is not None:
                self.store.erase()
            if self._offsets is not None:
                self._offset_chip().write_offsets((0.0, 0.0, 0.0), 0.0 if self.mag.KEY == "bno055" else None)
        self._active, self._staged, self._committed_here = identity, None, False

    def _close(self) -> None:
        if self._owns_bus:
            self.bus.close()


# --- opening ---


def _bus_name(bus):
    if isinstance(bus, int) or (isinstance(bus, str) and bus.isdigit()):
        return f"i2c bus {bus}"
    if isinstance(bus, str):
        return bus
    return getattr(bus, "name", None) or "the I2C bus"


def _find_imu(bus, imu_key, address, sleep):
    classes = [IMU_CHIPS[imu_key]] if imu_key else list(IMU_CHIPS.values())
    if imu_key:
        cls = classes[0]
        addresses = [address] if address is not None else list(cls.ADDRESSES)
        first_mismatch = stretch_error = None
        for addr in addresses:
            chip = cls(bus, addr, sleep)
            try:
                chip.check_identity(named=True)
                return chip
            except ChipMismatch as exc:
                first_mismatch = first_mismatch or exc
            except I2CError as exc:
                if cls.STRETCHES_CLOCK and bus.cannot_stretch_clock:
                    stretch_error = stretch_error or exc
                continue
        if first_mismatch is not None:
            raise first_mismatch
        if stretch_error is not None:
            raise stretch_error
        where = " or ".join(f"0x{a:02X}" for a in addresses)
        raise DeviceError(f"No {cls.NAME} answers at {where} on {bus.name}; check the wiring and the address.")
    found = []
    taken = set()
    for cls in classes:
        for addr in [address] if address is not None else cls.ADDRESSES:
            if addr not in taken and cls.is_present(bus, addr, sleep):
                chip = cls(bus, addr, sleep)
                chip.check_identity()  # a read: records which compatible part answered
                found.append(chip)
                taken.add(addr)
    if not found:
        names = ", ".join(cls.NAME for cls in classes)
        hint = ""
        if bus.cannot_stretch_clock:
            hint = f"; if it is a BNO055, {PI_CLOCK_STRETCH_REMEDY.format(chip='BNO055')}"
        raise DeviceError(f"No supported IMU chip ({names}) answers on {bus.name}; check the wiring or pass "
                          f"chip={hint}.")
    if len(found) > 1:
        listed = ", ".join(repr(chip) for chip in found)
        raise DeviceError(f"Found several IMU chips on {bus.name} ({listed}); pass chip= and address= to pick one.")
    return found[0]


def _find_mag(bus, imu, mag_key, mag_address, sleep):
    if imu.KEY in BUILT_IN_MAG:
        built_in = BUILT_IN_MAG[imu.KEY][0]
        if built_in == imu.KEY:
            return imu
        cls = MAG_CHIPS[built_in]
        mag = cls(bus, cls.ADDRESSES[0], sleep)
        try:
            mag.check_identity()
        except I2CError:
            raise DeviceError(
                f"The {cls.NAME} inside the {imu.NAME} at 0x{imu.address:02X} does not answer at "
                f"0x{cls.ADDRESSES[0]:02X} even with the I2C bypass on; the chip may be a variant without a "
                f"magnetometer (e.g. an MPU-6500 sold as MPU-9250)."
            ) from None
        return mag
    keys = [mag_key] if mag_key else list(SEPARATE_MAGS)
    for key in keys:
        cls = MAG_CHIPS[key]
        for addr in [mag_address] if mag_address is not None else cls.ADDRESSES:
            if cls.is_present(bus, addr, sleep):
                return cls(bus, addr, sleep)
    names = " or ".join(MAG_CHIPS[k].NAME for k in keys)
    raise DeviceError(f"No magnetometer ({names}) answers next to the {imu.NAME} on {bus.name}; check the wiring.")


def parse_eeprom(eeprom: Any) -> tuple[str, int] | None:
    """(kind, address) from eeprom= ("24c32", "24c32@0x51"); None for off. The type is required: from the 24C32 up
    the parts take 2-byte word addresses, and a write with the wrong width lands elsewhere and "will overwrite
    data" (Linux drivers/misc/eeprom/at24.c), and no read can tell the width."""
    if eeprom is None or eeprom is False or (isinstance(eeprom, str) and eeprom.lower() in ("no", "off", "none")):
        return None
    if isinstance(eeprom, int):
        given = 0x50 if isinstance(eeprom, bool) else eeprom
        raise DeviceError(f"Name the EEPROM's type as well as its address (like eeprom=24c32@0x{given:02X}; known: "
                          f"{', '.join(EEPROM_TYPES)}): a wrong address width overwrites data.")
    kind, _, address = str(eeprom).lower().partition("@")
    if kind not in EEPROM_TYPES:
        raise DeviceError(f"Unknown EEPROM type {eeprom!r}; known: {', '.join(EEPROM_TYPES)} (optionally "
                          "@0x50..0x57).")
    try:
        number = int(address, 0) if address else 0x50
    except ValueError:
        number = -1
    if not 0x50 <= number <= 0x57:
        raise DeviceError(f"An EEPROM address is 0x50..0x57, not {address!r} in eeprom={eeprom!r}.")
    return kind, number


def _open_store(bus, eeprom, clock):
    """(EepromCalibrationStore or None, note explaining why none).

    eeprom=True (the default) only looks: something answering at 0x50 is mentioned, never written, because its
    size (and so its address width) is unknown."""
    if eeprom is True:
        if bus.answers(0x50):
            return None, (" (something answers at 0x50, maybe an EEPROM: name its type, like eeprom=24c02 or "
                          "eeprom=24c32, to keep the calibration there)")
        return None, ""
    if isinstance(eeprom, Eeprom24C):
        chip = eeprom
    else:
        parsed = parse_eeprom(eeprom)
        if parsed is None:
            return None, " (EEPROM use was switched off)"
        kind, address = parsed
        chip = Eeprom24C(bus, address, kind, clock=clock.monotonic, sleep=clock.sleep)
    if not bus.answers(chip.address):
        raise DeviceError(f"No EEPROM answers at 0x{chip.address:02X} on {bus.name}.")
    return EepromCalibrationStore(chip), ""


def open_i2c_board(bus: Any, chip: str | None = None, address: int | None = None, profile: Any = None,
                   eeprom: Any = True, *, axes: Any = None, rate: float | None = None, mag_address: int | None = None,
                   clock: Clock | None = None, background: bool | None = None) -> I2CBoard:
    """Open the sensor board on an I2C bus.

    bus: a bus number (1 for /dev/i2c-1), a device path, or an open smbus2-style object (tests pass a fake).
    chip: "mpu9250", "icm20948", "bno055", "lsm6dsox+lis3mdl", ... (None: detect); address: the IMU chip's.
    profile: None (chip face up, x forward), an axis map "x=-y,y=x,z=z" or 3x3 matrix for the IMU chip,
      a dict {"imu": ..., "mag": ...}, or a BoardProfile.
      As one string: "imu:x=-y,y=x,z=z;mag:x=x,y=y,z=z". axes: the same as an IMU axis map (address option).
    eeprom: a type, optionally with its address ("24c02", "24c32@0x51"): magcal may then overwrite bytes 0-99 and
      128-227 with its two record slots; True (the default) only mentions a chip at 0x50 and never writes it;
      False or "no": none; or an Eeprom24C.
    rate: the sample rate start_stream() uses when called without one (None: the chip's native ~100 Hz).
    clock: an object with monotonic() and sleep(dt); background: poll in a thread (default: only with the real clock).
    """
    if axes is not None and profile is not None:
        raise DeviceError("Give the axis mapping once: as profile= or as axes=, not both.")
    if rate is not None and not rate > 0:
        raise DeviceError(f"Sample rate must be positive, got {rate}.")
    profile = axes if axes is not None else profile
    smbus, owned = open_bus(bus)
    i2c = I2CBus(smbus, name=_bus_name(bus), adapter=adapter_name(bus))
    clock_ = clock or SystemClock()
    try:
        imu_key, mag_key = parse_chip(chip) if chip else (None, None)
        imu = _find_imu(i2c, imu_key, address, clock_.sleep)
        imu.setup()
        mag = _find_mag(i2c, imu, mag_key, mag_address, clock_.sleep)
        if mag is not imu:
            mag.check_identity()
            mag.setup()
        board_profile = BoardProfile.build(imu.KEY, mag.KEY, profile)
        store, note = _open_store(i2c, eeprom, clock_)
        board = I2CBoard(i2c, imu, mag, board_profile, store, clock=clock, background=background, owns_bus=owned,
                         storage_note=note)  # fmt: skip
        board.default_rate_hz = rate
        return board
    except BaseException:
        if owned:
            i2c.close()
        raise


def scan(bus: Any, probe_bypass: bool = False) -> list[tuple[int, str]]:
    """[(address, chip key)] of the supported chips answering on the bus, sorted by address. Only reads.

    The magnetometer inside an MPU-9250 / ICM-20948 is listed when it answers (its host's I2C bypass is on).
    With probe_bypass, an identified MPU-9250 / ICM-20948 gets its bypass switched on for a moment to look, then
    restored: a write, so never by default. Something answering at 0x50-0x57 is listed as "eeprom?": no read can
    tell an EEPROM (or its size) from another chip there.
    """
    smbus, owned = open_bus(bus)
    i2c = I2CBus(smbus, name=_bus_name(bus))
    try:
        found = {}
        for cls in list(IMU_CHIPS.values()) + [MAG_CHIPS[k] for k in SEPARATE_MAGS]:
            for addr in cls.ADDRESSES:
                if addr not in found and cls.is_present(i2c, addr):
                    found[addr] = cls.KEY
        ak = _identify_akm(i2c)  # already reachable (bypass left on)
        if ak is None and probe_bypass:
            for addr, key in list(found.items()):
                if key in ("mpu9250", "icm20948"):
                    ak = _probe_behind_bypass(i2c, IMU_CHIPS[key](i2c, addr))
                    if ak:
                        break
        if ak is not None:
            found[0x0C] = ak
        for addr in range(0x50, 0x58):
            if addr not in found and i2c.answers(addr):
                found[addr] = "eeprom?"
        return sorted(found.items())
    finally:
        if owned:
            i2c.close()


def _identify_akm(bus):
    for key in ("ak09916", "ak8963"):  # both read 0x48 at register 0; only the AK09916 has WIA2 = 0x09
        if MAG_CHIPS[key].is_present(bus, 0x0C):
            return key
    return None


def _probe_behind_bypass(bus, host):
    try:
        with host.bypass_for_a_moment():
            return _identify_akm(bus)
    except DeviceError:
        return None


# --- i2c:// ---


def open_i2c(bus: Any, **options: Any) -> I2CBoard:
    """i2c://BUS: a bus number (or path, or an smbus2-style object) and open_i2c_board's options."""
    if isinstance(bus, str):
        if not bus.strip("/").isdigit():
            raise AddressError(f"An I2C address names a bus number, like i2c://1, not i2c://{bus}.")
        bus = int(bus.strip("/"))
    axes = options.get("axes")
    if isinstance(axes, str) and ":" not in axes:  # one map, in the one axes= syntax (per-sensor maps: the driver)
        options["axes"] = tuple(tuple(row) for row in parse_axes(axes).tolist())
    return open_i2c_board(bus, **options)


def _describe_chip(answer: Any) -> str:
    """A scan entry (an address, (address, name) or an object with address/name) as "0x68 mpu9250"."""
    if isinstance(answer, int):
        return f"0x{answer:02x}"
    if isinstance(answer, (tuple, list)) and answer:
        address, *rest = answer
        return f"0x{int(address):02x}" + (f" {rest[0]}" if rest and rest[0] else "")
    address = getattr(answer, "address", None)
    name = getattr(answer, "chip", None) or getattr(answer, "name", None)
    if address is not None:
        return f"0x{int(address):02x}" + (f" {name}" if name else "")
    return str(answer)


def i2c_buses(paths: Iterable[str] | None = None, scanner: Callable[[Any], Iterable[Any]] | None = None) -> Detected:
    """Each /dev/i2c-N with the chips that answer (scan, reads only); a bus that cannot be opened says why."""
    paths = sorted(glob.glob("/dev/i2c-*")) if paths is None else list(paths)
    if not paths:
        return Detected([], "No I2C buses (/dev/i2c-*) on this machine.")
    scanner = scanner or scan
    found = []
    for path in paths:
        number = path.rsplit("-", 1)[-1]
        entry = Found(kind="i2c", address=f"i2c://{number}", description=path)
        try:
            answers = scanner(int(number) if number.isdigit() else path)
        except Exception as exc:  # noqa: BLE001 - a bus we may not open is reported, not fatal
            entry.description = f"{path}: cannot scan ({exc})"
            if isinstance(exc, PermissionError) or "ermission" in str(exc):
                entry.description += "; add yourself to the i2c group"
        else:
            entry.details = [_describe_chip(a) for a in answers]
            entry.known_board = ", ".join(d for d in entry.details if not d.startswith("0x") or " " in d)
        found.append(entry)
    return Detected(found, "")


class I2CBackend(Backend):
    """i2c://BUS: sensor chips read directly by the host."""

    scheme = "i2c"
    form = "i2c://BUS[?chip=mpu9250&profile=...&eeprom=24c02|24c32@0x51], like i2c://1"
    options = {"chip": str, "profile": str, "axes": str, "rate": float, "address": lambda v: int(v, 0),
               "eeprom": str}

    @classmethod
    def open(cls, target: str, **options: Any) -> Board:
        return open_i2c(target, **options)

    @classmethod
    def detect_available(cls, paths: Iterable[str] | None = None,
                         scanner: Callable[[Any], Iterable[Any]] | None = None) -> Detected:
        return i2c_buses(paths, scanner)
