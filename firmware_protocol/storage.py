"""Power-safe two-slot storage of the calibration record, as pure functions over slot bytes.

A slot is 100 bytes: u32 generation, the 92-byte record, u32 CRC-32 over the first 96 bytes. The newest
valid slot is in force; a commit rewrites only the other (older or invalid) slot, so a power cut during
the write leaves the previous record in force (SPEC.md "Persistent storage").
"""

from .crc import crc32
from .errors import StorageError
from .record import RECORD_SIZE, CalibrationRecord, RecordError

SLOT_SIZE = 4 + RECORD_SIZE + 4  # 100
ERASED_GENERATION = 0xFFFFFFFF
ERASED_SLOT = b"\xff" * SLOT_SIZE
EEPROM_SLOT_ADDRESSES = (0, 128)  # 24C02 (256 bytes): slot 0 at 0, slot 1 at 128; page-aligned for every 24Cxx


def pack_slot(generation: int, record: CalibrationRecord) -> bytes:
    """The 100 bytes to write into a slot for `record` with this generation number."""
    if not 0 <= generation < ERASED_GENERATION:
        raise StorageError(f"Slot generation must be 0..0xFFFFFFFE, got {generation}.")
    head = generation.to_bytes(4, "little") + record.pack()
    return head + crc32(head).to_bytes(4, "little")


def parse_slot(slot: bytes) -> tuple[int, CalibrationRecord] | None:
    """(generation, record) of a valid slot, or None when it is erased, torn or corrupt."""
    slot = bytes(slot)
    if len(slot) < SLOT_SIZE:
        return None
    slot = slot[:SLOT_SIZE]  # a flash sector may be read whole; the slot is its first 100 bytes
    if int.from_bytes(slot[96:100], "little") != crc32(slot[:96]):
        return None
    generation = int.from_bytes(slot[0:4], "little")
    if generation == ERASED_GENERATION:
        return None
    try:
        record = CalibrationRecord.unpack(slot[4:96], validate=False)
    except RecordError:
        return None
    return generation, record


def read_slots(slot0: bytes, slot1: bytes) -> tuple[CalibrationRecord | None, int | None, int]:
    """What boot puts in force: (record, slot index, generation), or (None, None, 0) when neither is valid.

    The larger generation wins; on a tie (never produced by plan_commit) slot 0 wins.
    """
    best: tuple[CalibrationRecord | None, int | None, int] = (None, None, 0)
    for index, slot in enumerate((slot0, slot1)):
        parsed = parse_slot(slot)
        if parsed is not None and (best[1] is None or parsed[0] > best[2]):
            best = (parsed[1], index, parsed[0])
    return best


def plan_commit(slot0: bytes, slot1: bytes, record: CalibrationRecord) -> tuple[int, bytes]:
    """Where and what to write to persist `record`: (slot index, 100 slot bytes).

    Target is an invalid slot if there is one (slot 0 when both are), else the one with the smaller
    generation; the new generation is the newest valid one + 1 (1 when none is valid).
    """
    parsed = [parse_slot(slot0), parse_slot(slot1)]
    valid = [p[0] if p is not None else None for p in parsed]
    if valid[0] is None:
        target = 0
    elif valid[1] is None:
        target = 1
    else:
        target = 0 if valid[0] < valid[1] else 1
    newest = max((g for g in valid if g is not None), default=0)
    if newest + 1 >= ERASED_GENERATION:
        raise StorageError("Slot generation counter is exhausted; a factory reset is needed before the next commit.")
    return target, pack_slot(newest + 1, record)


def factory_reset_order(slot0: bytes, slot1: bytes) -> tuple[int, int]:
    """The order to erase the slots in for a factory reset: (first, second) slot indices.

    The slot not in force (the older or invalid one) goes first, so a power cut between the two erases leaves
    the record that was in force, never an older one (SPEC.md §11 "Factory reset").
    """
    in_force = read_slots(slot0, slot1)[1]
    return (0, 1) if in_force == 1 else (1, 0)
