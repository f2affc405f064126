"""Cut fixtures/logs/log171_excerpt.bin from the real ArduCopter 3.3 log log171.bin (dronekit/dronekit-la-testdata,
CC BY-SA 3.0; the excerpt keeps that licence, see fixtures/logs/README.md).

The excerpt is whole messages of the original, in their order, byte for byte: everything before the first IMU message
(the FMT, PARM and MSG records), then, from 138 s to 152 s of the flight (a full turn with a GPS fix), the messages a
log reader needs (IMU, IMU2, MAG, MAG2, ATT, GPS, CURR, CTUN).

    python tools/make_log_fixture.py PATH/TO/log171.bin
"""

import sys
from pathlib import Path


from magcal.logs.dataflash_format import read_dataflash_log

KEEP = ("IMU", "IMU2", "MAG", "MAG2", "ATT", "GPS", "CURR", "CTUN")
WINDOW_MS = (138_000, 152_000)
OUT = Path(__file__).resolve().parents[1] / "fixtures" / "logs" / "log171_excerpt.bin"


def main(source):
    data = Path(source).read_bytes()
    log = read_dataflash_log(source)
    prefix_end = int(log["IMU"].offsets[0])
    pieces = [(0, prefix_end)]
    for name in KEEP:
        messages = log[name]
        time = messages["T"] if name == "GPS" else messages["TimeMS"]  # GPS's TimeMS is the GPS week's time
        rows = (time >= WINDOW_MS[0]) & (time < WINDOW_MS[1])
        length = log.formats[name].length
        pieces += [(int(o), int(o) + length) for o in messages.offsets[rows]]
    pieces.sort()
    OUT.write_bytes(b"".join(data[a:b] for a, b in pieces))
    print(f"wrote {OUT}: {OUT.stat().st_size} bytes, {len(pieces) - 1} messages after the first {prefix_end} bytes")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python tools/make_log_fixture.py PATH/TO/log171.bin")
    main(sys.argv[1])
