"""Consensus of the turn: the largest part of a flat turn that agrees on one hard iron and one Earth field.

On a flat turn the field of world-fixed objects passed along the way is, seen from the board, partly the same
pattern as the board's own hard iron (docs/joint_fit.md, "identifiability"), so a fit over the whole turn, even a
robust one, pulls the hard iron and the start heading towards them. But such objects are local: a radiator
disturbs the stretch of the turn that passes it, not the rest. With the soft iron S held, each reading gives a
*linear* equation in the hard iron and the Earth field once the gyro's attitude R_k (yaw from 0) is known:

    R_k S m_k = R_k q + c          q = S h  (the hard iron),   c = the field in the yaw-0 frame

so candidate solutions are cheap. Every combination of three 30° arcs of the turn gives one (least squares on
those arcs); the candidate that the most readings agree with (residual under a few noise widths) wins, and is
refitted on the readings that agree with it until that set settles (RANSAC with a deterministic sample). The start
heading follows from c. This is written by hand: no library does RANSAC over a model whose samples are arcs.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from magcal.angles import wrap_360
from magcal.fit.common import FitData, attitude_matrices

ARC_DEG = 30.0  # a sample is three arcs of this width: enough readings for a stable 6-unknown fit
NOISE_WIDTHS = 5.0  # a reading agrees when its residual is under this many per-axis noise widths (the norm of
# 3-axis noise stays under 3.4 widths 99 % of the time; the rest is room for the filter's attitude error)
MIN_THRESHOLD_UT = 1.0
MIN_SHARE = 0.25  # weighted share of the readings that must agree; the weights balance directions, so this is a
# quarter of the turn's directions: less (one stretch of 60°, say) cannot separate the hard iron from the field
REFITS = 5
SOFT_IRON_ROUNDS = 2
SOFT_IRON_PRIOR = 0.1  # sigma of the horizontal soft iron's two unknowns in the refit


@dataclass
class Consensus:
    hard_iron: np.ndarray  # (3,) µT, body frame
    soft_iron: np.ndarray  # (3, 3) S with corrected = S @ (raw - hard_iron); unit z gain
    start_heading_rad: float  # psi0: the heading at yaw 0
    horizontal_uT: float  # H and V of the agreeing field, in corrected units
    vertical_uT: float
    share: float  # weighted share of the readings that agree
    agree: np.ndarray  # (n,) bool: the readings that agree


def reading_noise_uT(mag: np.ndarray) -> float:
    """Per-axis reading noise from second differences (robust; a slow turn barely moves the field per sample)."""
    if len(mag) < 10:
        return 0.5
    second = np.diff(mag, n=2, axis=0)
    return float(1.4826 * np.median(np.abs(second)) / np.sqrt(6.0))


def find_consensus(data: FitData) -> Consensus | None:
    """The consensus solution for these readings, or None when fewer than MIN_SHARE of them agree.

    The first round holds the soft iron at identity; the soft iron's horizontal part is then refitted on the
    readings that agreed and the consensus searched again; the round on which more readings agree is kept."""
    rot = attitude_matrices(data.yaw, data.pitch, data.roll)
    threshold = max(MIN_THRESHOLD_UT, NOISE_WIDTHS * reading_noise_uT(data.mag))
    soft, best = np.eye(3), None
    for _ in range(SOFT_IRON_ROUNDS):
        found = _ransac(data, rot, soft, threshold)
        if found is None:
            break
        if best is None or found.share > best.share:
            best = found
        soft = _refit_soft_iron(data, rot, found.agree)
    if best is None or best.share < MIN_SHARE:
        return None
    return best


def _ransac(data: FitData, rot: np.ndarray, soft: np.ndarray, threshold: float) -> Consensus | None:
    u = np.einsum("kij,jl,kl->ki", rot, soft, data.mag)
    design = np.concatenate([rot, np.broadcast_to(np.eye(3), rot.shape)], axis=2)  # (n, 3, 6): q, then c
    sw = np.sqrt(data.weight)
    arc = (wrap_360(np.degrees(data.yaw)) // ARC_DEG).astype(int)
    n_arcs = int(round(360.0 / ARC_DEG))
    members = [np.flatnonzero(arc == a) for a in range(n_arcs)]

    def solve(rows):
        a = design[rows] * sw[rows, None, None]
        return np.linalg.lstsq(a.reshape(-1, 6), (u[rows] * sw[rows, None]).ravel(), rcond=None)[0]

    def agreeing(x):
        return np.linalg.norm(u - design @ x, axis=1) < threshold

    # Every trio's least squares at once, from each arc's normal equations (sums over its readings): 220 small
    # solves batched instead of 220 calls over the readings, the same solutions (pinv is lstsq's minimum norm).
    weighted = design * sw[:, None, None]
    normal = np.einsum("kri,krj->kij", weighted, weighted)
    rhs = np.einsum("kri,kr->ki", weighted, u * sw[:, None])
    arc_normal = np.array([normal[m].sum(axis=0) for m in members])
    arc_rhs = np.array([rhs[m].sum(axis=0) for m in members])
    trios = [trio for trio in combinations(range(n_arcs), 3) if sum(len(members[a]) for a in trio) >= 6]
    best = None
    if trios:
        index = np.array(trios)
        solutions = np.einsum("tij,tj->ti", np.linalg.pinv(arc_normal[index].sum(axis=1)),
                              arc_rhs[index].sum(axis=1))
        # R_k q + c for every reading and trio (design @ x, without its identity half), squared distances to u
        diff = u[:, :, None] - (rot @ solutions[:, :3].T + solutions[:, 3:].T[None])  # (n, 3, trios)
        scores = data.weight @ (np.einsum("kit,kit->kt", diff, diff) < threshold**2)
        best = solutions[int(np.argmax(scores))]
    if best is None:
        return None
    agree = agreeing(best)
    for _ in range(REFITS):  # refit on the agreeing readings until that set stops changing
        if agree.sum() < 6:
            return None
        best = solve(np.flatnonzero(agree))
        again = agreeing(best)
        if np.array_equal(again, agree):
            break
        agree = again
    q, c = best[:3], best[3:]
    return Consensus(
        hard_iron=np.linalg.solve(soft, q),
        soft_iron=soft,
        start_heading_rad=float(np.arctan2(-c[1], c[0])),
        horizontal_uT=float(np.hypot(c[0], c[1])),
        vertical_uT=float(c[2]),
        share=float(np.sum(data.weight[agree]) / np.sum(data.weight)),
        agree=agree,
    )


def _refit_soft_iron(data: FitData, rot: np.ndarray, agree: np.ndarray) -> np.ndarray:
    """S = I + E, E the horizontal, trace-free soft iron (e1, e2), fitted with q and c on the agreeing readings.

    R (I + E) m = R q + c is linear in (e1, e2, q, c): R E m = e1 R (mx, -my, 0) + e2 R (my, mx, 0). A ridge
    (SOFT_IRON_PRIOR) keeps E small when the agreeing part of the turn is too short to tell it."""
    r, m, sw = rot[agree], data.mag[agree], np.sqrt(data.weight[agree])
    zero = np.zeros(len(m))
    col1 = np.einsum("kij,kj->ki", r, np.column_stack([m[:, 0], -m[:, 1], zero]))
    col2 = np.einsum("kij,kj->ki", r, np.column_stack([m[:, 1], m[:, 0], zero]))
    design = np.concatenate([col1[:, :, None], col2[:, :, None], -r, -np.broadcast_to(np.eye(3), r.shape)], axis=2)
    rhs = -np.einsum("kij,kj->ki", r, m)
    noise = max(reading_noise_uT(data.mag), 0.05)
    a = np.vstack([(design * sw[:, None, None]).reshape(-1, 8) / noise, np.eye(2, 8) / SOFT_IRON_PRIOR])
    b = np.concatenate([(rhs * sw[:, None]).ravel() / noise, np.zeros(2)])
    e1, e2 = np.linalg.lstsq(a, b, rcond=None)[0][:2]
    return np.array([[1 + e1, e2, 0.0], [e2, 1 - e1, 0.0], [0.0, 0.0, 1.0]])

