"""A body-fixed offset the calibration does not know (a magnet attached, a battery swapped, a stale hard iron):
found from the rotation where the readings show one, and taken out of the calibrated field."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2


@dataclass(frozen=True)
class OffsetRun:
    """A stretch of the recording that showed a body-fixed offset."""

    start_s: float
    end_s: float
    offset_uT: tuple[float, float, float]


def body_offsets(t, m_b, valid, R_g, block_s, max_run_s, correlation_s, false_alarm, prior_uT,
                 field_tolerance=None, field_uT=None):
    """The body-fixed offset o(t) (µT, (N, 3)) the readings show (0 where they show none), and its runs.

    The model: the recording falls into runs; within a run the field is fixed in the gyro frame (F) and the
    readings are either m_b = R_g^T F + e or m_b = R_g^T F + o + e. Turning separates the two: F turns in the
    body, o does not. A room's disturbance is fixed in space, so it does not fit as an offset, and a board that
    turns about one axis only cannot show the offset's part along it.

    - The runs come from optimal partitioning (dynamic programming over blocks of `block_s` seconds, runs of at
      most `max_run_s`, over which the gyro frame's drift is negligible) of the Gaussian log-likelihood, each run
      with its own error variance. Neighbouring readings' errors are not independent, so a run of d seconds
      counts as d / `correlation_s` independent readings. A new run costs the chi-square quantile at
      `false_alarm` with 4 degrees of freedom (its field and variance).
    - A run takes an offset when the readings are more than 1 / `false_alarm` times likelier with one than
      without (the Bayes factor, closed form for this linear Gaussian model, with the offset a priori within
      `prior_uT` in each axis). The Bayes factor charges for what the motion cannot tell apart: an offset the
      turns hardly determine is not taken, and the estimate (the posterior mean) shrinks towards the
      calibration in the directions the turns leave open.
    - An offset stronger than the run's field is not taken: the readings then show no usable field.
    - With `field_tolerance` (a fraction, the filter's same-field tolerance): an offset whose removal moves the
      run's field strength further from the local strength by more than that fraction is not taken. The local
      strength is `field_uT` (the calibration's saved field) when known, else the median strength of the
      readings. The run's field is the Earth's, and taking out a real offset leaves it at the Earth's strength;
      an offset that breaks the strength is the turns' poorly determined direction (near level, body z is the
      field's vertical, which the run's own field absorbs as well) fitted to errors that follow the tilt. On the
      real flight log171 (docs/heading.md) the search took 7-9 µT along body z in three runs, which moved the
      field from the recording's 62.8 µT to 54-56 µT.
    """
    offsets = np.zeros((len(t), 3))
    rows = np.flatnonzero(valid & np.isfinite(m_b).all(axis=1))
    if rows.size < 20:
        return offsets, []
    # blocks that hold readings, numbered in order (a gap in the recording holds no block)
    slot = np.floor((t[rows] - t[0]) / block_s).astype(np.int64)
    slots, block_of_row = np.unique(slot, return_inverse=True)
    n_blocks = len(slots)
    sums = _prefix_sums(block_of_row, n_blocks, m_b[rows], R_g[rows])
    strength = None
    if field_tolerance is not None:
        known = field_uT is not None and np.isfinite(field_uT) and field_uT > 0
        local = float(field_uT) if known else float(np.median(np.linalg.norm(m_b[rows], axis=1)))
        strength = (local, field_tolerance * local)
    max_len = max(1, int(round(max_run_s / block_s)))
    new_run, evidence = chi2.ppf(1.0 - false_alarm, 4), 2.0 * np.log(1.0 / false_alarm)
    best = np.full(n_blocks + 1, np.inf)  # best[j]: the cost of the best partition of blocks [0, j)
    best[0] = 0.0
    start = np.zeros(n_blocks + 1, dtype=int)
    chosen: list = [None] * (n_blocks + 1)
    for j in range(1, n_blocks + 1):
        # runs [i, j) that span at most max_run_s
        first = np.arange(int(np.searchsorted(slots, slots[j - 1] - max_len + 1)), j)
        cost, run_offsets = _run_costs(sums, first, j, block_s, correlation_s, prior_uT, evidence, strength)
        total = best[first] + cost + new_run
        k = int(np.argmin(total))
        best[j], start[j], chosen[j] = total[k], first[k], run_offsets[k]
    runs = []
    j = n_blocks
    while j > 0:  # walk the chosen partition back
        i = int(start[j])
        if chosen[j] is not None:  # the rows from the run's first reading to the next run's first
            inside = np.zeros(len(t), bool)
            inside[rows[np.searchsorted(block_of_row, i)]:] = True
            if j < n_blocks:
                inside[rows[np.searchsorted(block_of_row, j)]:] = False
            offsets[inside] = chosen[j]
            times = t[inside]
            runs.append(OffsetRun(float(times[0]), float(times[-1]), tuple(float(v) for v in chosen[j])))
        j = i
    return offsets, runs[::-1]


def _prefix_sums(block, n_blocks, y, R_g):
    """Cumulative per-block sums of the normal equations of [R_g^T, I] x = y: (N 6x6, b 6, y'y, count)."""
    body_from_gyro = np.transpose(R_g, (0, 2, 1))
    a = np.concatenate([body_from_gyro, np.broadcast_to(np.eye(3), body_from_gyro.shape)], axis=2)  # (r, 3, 6)
    normal = np.zeros((n_blocks, 6, 6))
    rhs = np.zeros((n_blocks, 6))
    yy = np.zeros(n_blocks)
    count = np.zeros(n_blocks)
    np.add.at(normal, block, np.einsum("rki,rkj->rij", a, a))
    np.add.at(rhs, block, np.einsum("rki,rk->ri", a, y))
    np.add.at(yy, block, np.einsum("rk,rk->r", y, y))
    np.add.at(count, block, 1.0)
    return tuple(np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)]) for x in (normal, rhs, yy, count))


def _run_costs(sums, first, end, block_s, correlation_s, prior_uT, evidence, strength=None):
    """For the runs [first_k, end): the cost (-2 log-likelihood in independent readings, less the offset's
    evidence beyond `evidence` where one is taken) and the offset taken (None where none is). `strength`
    (local µT, tolerance µT), if given, refuses an offset that moves the run's field strength away from it."""
    normal_p, rhs_p, yy_p, count_p = sums
    normal, rhs = normal_p[end] - normal_p[first], rhs_p[end] - rhs_p[first]
    yy, count = yy_p[end] - yy_p[first], count_p[end] - count_p[first]
    n_eff = np.maximum(1.0, (end - first) * block_s / correlation_s)
    cost = np.where(count == 0, 0.0, np.inf)  # a run of one or two readings cannot be judged: it must merge
    offsets: list = [None] * len(first)
    idx = np.flatnonzero(count >= 3)
    if idx.size == 0:
        return cost, offsets
    nn, bb, cc, k = normal[idx], rhs[idx], yy[idx], count[idx]
    # the field alone: its normal matrix is sum R R^T = count * I, so F is the mean of R_g m
    field = bb[:, :3] / k[:, None]
    variance = np.maximum(cc - np.einsum("ki,ki->k", field, bb[:, :3]), 1e-12) / (3.0 * k)
    cost[idx] = 3.0 * n_eff[idx] * np.log(variance)
    # the offset with F eliminated: its information and score, each reading weighted n_eff / count
    weight = n_eff[idx] / k / variance
    n_of = nn[:, 3:, :3]
    info = (nn[:, 3:, 3:] - n_of @ np.transpose(n_of, (0, 2, 1)) / k[:, None, None]) * weight[:, None, None]
    score = (bb[:, 3:] - np.einsum("kij,kj->ki", n_of, field)) * weight[:, None]
    posterior = np.linalg.inv(info + np.eye(3) / prior_uT**2)
    offset = np.einsum("kij,kj->ki", posterior, score)
    two_log_bf = np.einsum("ki,ki->k", score, offset) - np.linalg.slogdet(np.eye(3) + prior_uT**2 * info)[1]
    gain = two_log_bf - evidence
    take = (k >= 10) & (gain > 0) & (np.linalg.norm(offset, axis=1) < np.linalg.norm(field, axis=1))
    if strength is not None:
        local, tolerance = strength
        field_with = field - np.einsum("kij,kj->ki", nn[:, :3, 3:], offset) / k[:, None]
        worse = (np.abs(np.linalg.norm(field_with, axis=1) - local)
                 - np.abs(np.linalg.norm(field, axis=1) - local))
        take &= worse <= tolerance
    cost[idx] = np.where(take, cost[idx] - gain, cost[idx])
    for i, use, o in zip(idx, take, offset):
        if use:
            offsets[i] = o
    return cost, offsets
