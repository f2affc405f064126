"""EKF accuracy against the simulator's truth, for the README table.

Run: `python tools/ekf_accuracy.py [--seeds 10]`. For each place: roll/pitch RMS error, and the error of the yaw
change over the turn with the still-period gyro bias removed and without bias handling; for the default
hand-held simulation and for a calm hand with a scale-free gyro (which isolates what bias handling can do).
"""

import argparse

import numpy as np

from devices.simulated import simulate
from devices.simulated.hand import Hand
from devices.simulated.sensors import SensorSpec
from magcal.angles import wrap_180
from magcal.ekf import track_attitude


def yaw_turn_error(cols, meta, track):
    t = cols["t"]
    i0, i1 = np.searchsorted(t, [float(meta["turn_start_s"]), float(meta["turn_end_s"])])
    i1 = min(i1, len(t) - 1)
    true = np.unwrap(np.radians(cols["heading_true"]))
    return float(np.degrees((track.yaw[i1] - track.yaw[i0]) - (true[i1] - true[i0])))


def measure(place, seeds, **options):
    rows = []
    for seed in range(seeds):
        sim = simulate(place, seed=seed, still_s=5.0, **options)
        c = sim.columns
        accel = np.column_stack([c["ax"], c["ay"], c["az"]])
        gyro = np.column_stack([c["gx"], c["gy"], c["gz"]])
        with_bias = track_attitude(c["t"], accel, gyro)
        without = track_attitude(c["t"], accel, gyro, gyro_bias=(0, 0, 0))
        roll = np.sqrt(np.mean(wrap_180(np.degrees(with_bias.roll) - c["roll_true"]) ** 2))
        pitch = np.sqrt(np.mean(wrap_180(np.degrees(with_bias.pitch) - c["pitch_true"]) ** 2))
        rows.append((roll, pitch, abs(yaw_turn_error(c, sim.metadata, with_bias)),
                     abs(yaw_turn_error(c, sim.metadata, without))))
    return np.array(rows)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    args = parser.parse_args()
    print(f"{'case':<30} {'roll RMS':>9} {'pitch RMS':>10} {'|yaw err| bias removed':>23} "
          f"{'|yaw err| no bias handling':>27}")
    # The magnetometer plays no part here, so the place does not matter; the hand and the gyro's scale error do.
    cases = [
        ("hand-held (simulator default)", "A", {}),
        ("hand-held, scale-free gyro", "A", {"sensors": SensorSpec(gyro_scale_sigma=0.0)}),
        ("calm hand", "A", {"hand": Hand.steady()}),
        ("calm hand, scale-free gyro", "A", {"hand": Hand.steady(), "sensors": SensorSpec(gyro_scale_sigma=0.0)}),
    ]
    for label, place, options in cases:
        r = measure(place, args.seeds, **options)
        print(f"{label:<30} {r[:, 0].mean():8.2f}° {r[:, 1].mean():9.2f}° "
              f"{np.median(r[:, 2]):10.2f}° (max {r[:, 2].max():5.2f}°) "
              f"{np.median(r[:, 3]):13.2f}° (max {r[:, 3].max():5.2f}°)")


if __name__ == "__main__":
    main()
