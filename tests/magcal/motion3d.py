"""A synthetic hand-held board tumbled through many orientations, with known calibration and gyro bias.

The simulator in devices/simulated makes level turns; these tests need the other kind of motion people record
(a phone waved about, a board rolled in the hand), with exact truth. The model is the one the fits assume:
m = soft_iron^-1 R^T B + hard_iron + noise, gyro = body rate + bias + noise, accel = R^T (0, 0, -g) + noise.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from magcal.recording import Recording


def tumble(seconds=40.0, rate_hz=100.0, hard_iron=(20.0, -15.0, 30.0), soft_iron=None, gyro_bias=(0.01, -0.02, 0.015),
           field_uT=48.0, dip_deg=60.0, turn_rad_s=1.2, mag_noise=0.3, seed=0, still_s=0.0, level=False,
           turns=1.1) -> Recording:
    """A recording of smooth random 3-D rotation (level=True: `turns` yaw turns with a few degrees of wobble instead),
    optionally with `still_s` seconds still at the start. Truth in metadata and a heading_true column."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz
    freqs = rng.uniform(0.05, 0.3, (3, 3))
    phases = rng.uniform(0, 2 * np.pi, (3, 3))
    w = np.stack([sum(np.sin(2 * np.pi * freqs[a, k] * t + phases[a, k]) for k in range(3)) for a in range(3)], 1)
    w *= turn_rad_s / 1.7
    if level:
        w[:, :2] *= 0.05
        w[:, 2] = 2 * np.pi / seconds * turns * (1 + 0.3 * np.sin(2 * np.pi * 0.1 * t))
    w[t < still_s] = 0.0
    rotations = [Rotation.identity()]
    for k in range(1, n):
        rotations.append(rotations[-1] * Rotation.from_rotvec(w[k] / rate_hz))
    r = Rotation.concatenate(rotations)
    b_nav = field_uT * np.array([np.cos(np.radians(dip_deg)), 0.0, np.sin(np.radians(dip_deg))])
    soft = np.eye(3) if soft_iron is None else np.asarray(soft_iron, dtype=float)
    body_field = r.inv().apply(b_nav)
    mag = body_field @ np.linalg.inv(soft).T + np.asarray(hard_iron) + rng.normal(0, mag_noise, (n, 3))
    accel = r.inv().apply([0.0, 0.0, -9.80665]) + rng.normal(0, 0.05, (n, 3))
    gyro = w + np.asarray(gyro_bias) + rng.normal(0, 0.003, (n, 3))
    yaw = np.degrees(r.as_euler("ZYX")[:, 0]) % 360.0
    columns = {"t": t, "ax": accel[:, 0], "ay": accel[:, 1], "az": accel[:, 2], "gx": gyro[:, 0], "gy": gyro[:, 1],
               "gz": gyro[:, 2], "mx": mag[:, 0], "my": mag[:, 1], "mz": mag[:, 2], "heading_true": yaw}
    metadata = {"true_hard_iron": list(hard_iron), "true_gyro_bias": list(gyro_bias), "field_uT": field_uT}
    return Recording.from_columns(columns, metadata, source="<tumble>")
