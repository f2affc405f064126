"""Heading filter vs VQF on the BROAD excerpts, and the filter's speed.

    python bench/heading.py [DATA_DIR]

For each recording: heading RMS error (deg) against `heading_true` for magcal's heading filter and for VQF's
offline 9-D filter (`vqf.offlineVQF`) on the same calibrated magnetometer data. BROAD's magnetometers are already
calibrated, so the calibration is the identity with the field strength and dip measured on the data (quasi-static
rows: |f| within 0.3 m/s^2 of gravity, turning slower than 0.5 rad/s). Trial 36 also runs with the magnet's known
hard iron, (0.1, 0.2, 6.1) µT. Each filter has two numbers: the RMS error, and the RMS once the recording's
constant heading offset is taken out (BROAD's truth has its north from the field at the rest pose; see the second
table). The second table gives, for the magnetometer rows at rest and while turning, the calibrated field turned
into the truth's frame (truth heading, the filter's roll and pitch): strength, dip and the angle of its horizontal
part from the truth's north. The last lines are the time per 10k rows, on the clock and in CPU time (the second
does not count other processes sharing the machine).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from magcal.angles import wrap_180
from magcal.calibration import Calibration
from magcal.heading import track_heading
from magcal.recording import read_recording

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
FILES = ("broad_01_slow_rotation.csv", "broad_04_slow_rotation_breaks.csv", "broad_36_attached_magnet.csv")
MAGNET_UT = (0.1, 0.2, 6.1)  # trial 36, README
MAGNET_ON_S = (7.6, 68.1)


def field_and_dip(rec, cal: Calibration, rows=None):
    """Median field strength (µT) and dip (deg) of the corrected field over quasi-static rows."""
    f = np.linalg.norm(rec.accel, axis=1)
    quiet = rec.has_mag & (np.abs(f - np.median(f)) < 0.3) & (np.linalg.norm(rec.gyro, axis=1) < 0.5)
    if rows is not None:
        quiet &= rows
    m = cal.correct(rec.mag[quiet])
    down = -rec.accel[quiet] / f[quiet, None]
    magnitude = np.linalg.norm(m, axis=1)
    dip = np.degrees(np.arcsin(np.sum(m * down, axis=1) / magnitude))
    return float(np.median(magnitude)), float(np.median(dip))


def vqf_heading(rec, cal: Calibration) -> np.ndarray:
    """VQF's offline 9-D heading (deg) on the calibrated data. VQF works in a z-up frame: FRD -> FLU first."""
    import vqf
    from scipy.spatial.transform import Rotation

    to_flu = np.array([1.0, -1.0, -1.0])
    mag = cal.correct(rec.mag)
    if np.isnan(mag).any():  # VQF wants a reading on every row: hold the last one
        idx = np.maximum.accumulate(np.where(rec.has_mag, np.arange(len(rec)), 0))
        mag = mag[idx]
    out = vqf.offlineVQF(np.ascontiguousarray(rec.gyro * to_flu), np.ascontiguousarray(rec.accel * to_flu),
                         np.ascontiguousarray(mag * to_flu), float(np.median(np.diff(rec.t))))
    q = out["quat9D"]  # w, x, y, z: sensor (FLU) -> east-north-up
    x_axis = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()[:, :, 0]
    return np.degrees(np.arctan2(x_axis[:, 0], x_axis[:, 1])) % 360.0


def heading_errors(heading, truth) -> np.ndarray:
    """Heading minus truth (deg, wrapped to ±180) on the rows that have a truth."""
    ok = ~np.isnan(truth)
    return wrap_180(heading[ok] - truth[ok])


def rms_error(heading, truth) -> float:
    return float(np.sqrt(np.mean(heading_errors(heading, truth) ** 2)))


def offset_free_error(heading, truth) -> float:
    """RMS error (deg) once the recording's constant heading offset (the mean error) is taken out."""
    return float(np.std(heading_errors(heading, truth)))


def field_in_truth_frame(rec, cal: Calibration, track, rows):
    """Median strength (µT), dip (deg) and horizontal angle from the truth's north (deg, clockwise) of the
    calibrated field over `rows`, turned into NED with the truth heading and the filter's roll and pitch."""
    from scipy.spatial.transform import Rotation

    rows = rows & rec.has_mag & ~np.isnan(rec.extra["heading_true"])
    angles = np.column_stack([rec.extra["heading_true"][rows], track.pitch[rows], track.roll[rows]])
    ned = Rotation.from_euler("ZYX", angles, degrees=True).apply(cal.correct(rec.mag[rows]))
    strength = np.linalg.norm(ned, axis=1)
    dip = np.degrees(np.arcsin(ned[:, 2] / strength))
    return float(np.median(strength)), float(np.median(dip)), float(np.median(np.degrees(np.arctan2(ned[:, 1],
                                                                                                     ned[:, 0]))))


def cases(data_dir: Path):
    for name in FILES:
        path = data_dir / name
        if not path.exists():
            continue
        rec = read_recording(path)
        if "36" in name:
            clean = (rec.t < MAGNET_ON_S[0]) | (rec.t > MAGNET_ON_S[1])
            field, dip = field_and_dip(rec, Calibration.identity(), clean)
            yield name, "identity", rec, Calibration.identity(field, dip)
            magnet = Calibration(hard_iron=np.array(MAGNET_UT), soft_iron=np.eye(3), deviation=np.zeros(5),
                                 heading_mode="tilt", field_uT=field, dip_deg=dip, method="external")
            yield name, "magnet hard iron", rec, magnet
        else:
            yield name, "identity", rec, Calibration.identity(*field_and_dip(rec, Calibration.identity()))


def main(argv):
    data_dir = Path(argv[1]) if len(argv) > 1 else DATA
    print(f"{'file':36s} {'calibration':17s} {'field':>6s} {'dip':>5s} {'magcal':>7s} {'offset-free':>11s} "
          f"{'vqf':>6s} {'offset-free':>11s}  coasted")
    rows = 0
    elapsed = cpu = 0.0
    north_rows = []
    for name, label, rec, cal in cases(data_dir):
        start, start_cpu = time.perf_counter(), time.process_time()
        track = track_heading(rec, cal)
        elapsed += time.perf_counter() - start
        cpu += time.process_time() - start_cpu
        rows += len(rec)
        truth = rec.extra["heading_true"]
        theirs = vqf_heading(rec, cal)
        print(f"{name:36s} {label:17s} {cal.field_uT:6.1f} {cal.dip_deg:5.1f} {rms_error(track.heading, truth):7.2f} "
              f"{offset_free_error(track.heading, truth):11.2f} {rms_error(theirs, truth):6.2f} "
              f"{offset_free_error(theirs, truth):11.2f}  {track.coasted_fraction:.0%}")
        if label == "identity" and "36" not in name:  # 36: the magnet is on the board for most of the turning
            rate = np.linalg.norm(rec.gyro, axis=1)
            for state, sel in (("at rest", rate < 0.05), ("turning", rate > 0.3)):
                north_rows.append((name, state, *field_in_truth_frame(rec, cal, track, sel)))
    if rows == 0:
        print(f"no BROAD files in {data_dir}")
        return 1
    print(f"\n{'file':36s} {'rows':8s} {'field':>6s} {'dip':>5s} {'from truth north':>17s}")
    for name, state, strength, dip, angle in north_rows:
        print(f"{name:36s} {state:8s} {strength:6.1f} {dip:5.1f} {angle:17.2f}")
    print(f"heading_filter_time_per_10k_rows: {elapsed / rows * 1e4:.3f} s")
    print(f"heading_filter_cpu_time_per_10k_rows: {cpu / rows * 1e4:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
