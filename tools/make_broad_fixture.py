"""Cut the BROAD test fixture: 28 s of trial 36 with the magnet attached, from the shared development excerpt.

    python tools/make_broad_fixture.py [--source /work/shared/data/broad/broad_36_attached_magnet.csv]

Rows with excerpt time 10.0 <= t < 38.0 s are kept unchanged (values and the heading_true column as in the
source) except that t is shifted to start at 0. In that window the magnet is attached all the time (attached at
t ~ 7.6 s, removed at ~ 68.1 s), the board is still until ~ 3.6 s (fixture time) and then moves, so the window
holds one constant body-fixed hard iron of about (0.1, 0.2, 6.1) µT (FRD) on top of the bare board's calibration.
"""

import argparse
from pathlib import Path

import numpy as np

from magcal.recording import read_recording, write_recording

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SOURCE = REPO.parent / "shared" / "data" / "broad" / "broad_36_attached_magnet.csv"
TARGET = REPO / "fixtures" / "broad" / "broad_36_magnet_on_28s.csv"
START_S, END_S = 10.0, 38.0


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, default=DEFAULT_SOURCE)
    parser.add_argument("--target", type=Path, default=TARGET)
    args = parser.parse_args()
    rec = read_recording(args.source)
    cut = rec.select((rec.t >= START_S) & (rec.t < END_S))
    cut.t = np.round(cut.t - cut.t[0], 4)
    cut.metadata = {
        "source": ("BROAD dataset (Laidig, Caruso, Cereatti, Seel, Data 6(7), 2021), "
                   "trial 36_disturbed_magnet_attached, CC-BY-4.0"),
        "cut": (f"rows {START_S:g} <= t < {END_S:g} s of {args.source.name} (t shifted to 0) "
                "by tools/make_broad_fixture.py"),
        "magnet": "attached during the whole excerpt: body-fixed hard iron of about 0.1 0.2 6.1 uT (FRD)",
        "frame": ("body FRD = (x_imu, -y_imu, -z_imu); heading_true from the optical reference, "
                  "deg clockwise from magnetic north"),
    }
    args.target.parent.mkdir(parents=True, exist_ok=True)
    write_recording(args.target, cut)
    print(f"wrote {len(cut)} rows to {args.target}")


if __name__ == "__main__":
    main()
