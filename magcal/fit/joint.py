"""The joint fit (beyond the paper): magnetometer and gyro track fitted together, with world-fixed disturbances.

Model of the raw reading k (docs/joint_fit.md has the derivation):

    m_k = M R(psi_k, pitch_k, roll_k)^T B(psi_k) + h,      psi_k = psi0 + (1 + kappa) yaw_k
    B(psi) = (H, 0, V) + sum_{n=1,2} (a_n cos n psi + b_n sin n psi)      (a_n, b_n: 3-vectors, NED)

M = soft_iron^-1 (symmetric), h the hard iron, psi0 the heading at yaw 0, kappa the gyro's yaw scale error, H and
V the Earth field's horizontal and vertical parts and the optional Fourier terms (N_HARMONICS, default 0) the
field of world-fixed objects as the board passes them along the turn. The EKF gives roll, pitch and yaw;
everything else (13 unknowns, 12 more per harmonic) is fitted by robust least squares (Cauchy loss, so strongly
disturbed stretches of the turn stop pulling) with priors that settle what one flat turn cannot tell apart:
trace(M) = 3 fixes the overall gain (only the field's direction matters), a ridge on the Fourier terms lets the
body-fixed hard iron take what both could explain, a weak prior keeps M near identity, and kappa is held at 0
unless asked for (estimate_gyro_scale=True).

On a flat turn a second stage (magcal/fit/consensus.py) then replaces h, M, psi0, H and V by what the largest
part of the turn agrees on: the field of world-fixed objects mimics a hard iron on a flat turn, but only over the
stretch of the turn that passes them, so the whole-turn fit is pulled and the consensus is not. Then the gyro's
drift over the turn, measured by the magnetometer at the opening and closing stills (magcal/fit/closure.py), is
taken out of the yaw and the consensus searched again.

The Calibration keeps h and soft_iron = M^-1 (scaled to unit determinant) and turns the rest into the compass
deviation curve A..E, fitted to the corrected heading minus the model heading psi_k.
"""

from __future__ import annotations

import numpy as np

from magcal.angles import wrap_180
from magcal.fit import budget
from magcal.fit.common import (MIN_SPREAD_RATIO, FitData, FitResult, apply_deviation, attitude_matrices,
                               field_spread, fit_deviation, heading_rms_vs_gyro, heading_tilt,
                               make_calibration, spread_ratio)
from magcal.fit.ellipsoid import QuadricFitError, magnetometer_only_fit
from magcal.fit.closure import drift_rate
from magcal.fit.consensus import find_consensus
from magcal.fit.coverage import MIN_REGIONS, field_directions, gaps
from magcal.fit.lsq import levenberg_marquardt
from magcal.fit.quality import Gates, matrix_bound_problems
from magcal.threads import single_threaded_blas

CONSENSUS_PER_BIN = 8  # the consensus sees the turn's reading budget (budget.yaw_budget) with this many per bin
NOISE_UT = 0.5  # expected per-axis reading noise; residuals are in units of it
ROBUST_SCALE = 1.0  # the Cauchy loss stops trusting a residual beyond about this many noise units
GRADUATED_SCALES = (None, 3.0 * ROBUST_SCALE, ROBUST_SCALE)  # plain least squares, then Cauchy ever narrower
PRIOR_GAIN = 1e-4
PRIOR_FOURIER_UT = 5.0
PRIOR_SOFT = 0.3
HELD_SOFT = 1e-4  # the soft iron's sigma when the motion does not determine it: held at identity
PRIOR_KAPPA = 0.02  # when the gyro scale is estimated (estimate_gyro_scale=True)
FIXED_KAPPA = 1e-6  # otherwise: held at the gyro's own scale
MAX_KAPPA = 0.1
DEVIATION_MAX_TILT_DEG = 20.0  # tilt up to which readings count as a flat turn for the deviation curve
DEVIATION_MIN_LEVEL_FRACTION = 0.8  # below this share of level readings the motion is 3-D: no curve
N_HARMONICS = 0  # nav-field Fourier terms; 0 by measurement (docs/joint_fit.md, "Why no Fourier terms")

_IU = ([0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2])  # upper-triangle order of the six soft-iron unknowns
_N_BASE = 13  # h (3), M (6), psi0, H, V, kappa


def _sym(p) -> np.ndarray:
    return np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])


def body_field(psi, pitch, roll, b_nav) -> np.ndarray:
    """R(psi, pitch, roll)^T b_nav for each reading: the nav-frame field seen in the body frame (n, 3)."""
    c, s = np.cos(psi), np.sin(psi)
    ux = c * b_nav[:, 0] + s * b_nav[:, 1]
    uy = -s * b_nav[:, 0] + c * b_nav[:, 1]
    uz = b_nav[:, 2]
    ct, st = np.cos(pitch), np.sin(pitch)
    vx, vz = ct * ux - st * uz, st * ux + ct * uz
    cr, sr = np.cos(roll), np.sin(roll)
    return np.column_stack([vx, cr * uy + sr * vz, -sr * uy + cr * vz])


def fourier_basis(psi: np.ndarray) -> np.ndarray:
    columns = [f(n * psi) for n in range(1, N_HARMONICS + 1) for f in (np.cos, np.sin)]
    return np.column_stack(columns) if columns else np.zeros((len(psi), 0))


class JointModel:
    """The model above over one set of readings; `params` is the flat vector of unknowns."""

    def __init__(self, data: FitData, kappa_sigma: float = FIXED_KAPPA, soft_sigma: float = PRIOR_SOFT):
        self.data = data
        self.sw = np.sqrt(data.weight)
        self.kappa_sigma = kappa_sigma
        self.soft_sigma = np.broadcast_to(np.asarray(soft_sigma, dtype=float), (6,)).copy()  # per unknown of M

    @staticmethod
    def unpack(p):
        h, m = p[:3], _sym(p[3:9])
        psi0, big_h, big_v, kappa = p[9:13]
        fourier = p[_N_BASE:].reshape(3, 2 * N_HARMONICS)
        return h, m, psi0, big_h, big_v, kappa, fourier

    def heading(self, p) -> np.ndarray:
        """Model heading psi_k (rad)."""
        return p[9] + (1.0 + p[12]) * self.data.yaw

    def nav_field(self, p, psi) -> np.ndarray:
        _, _, _, big_h, big_v, _, fourier = self.unpack(p)
        b = fourier_basis(psi) @ fourier.T
        b[:, 0] += big_h
        b[:, 2] += big_v
        return b

    def predict(self, p) -> np.ndarray:
        h, m, *_ = self.unpack(p)
        psi = self.heading(p)
        return body_field(psi, self.data.pitch, self.data.roll, self.nav_field(p, psi)) @ m + h  # M symmetric

    def _body_from_nav(self, psi) -> np.ndarray:
        """R(psi, pitch, roll)^T for each reading (n, 3, 3), built once per Jacobian for its four rotations."""
        return attitude_matrices(psi, self.data.pitch, self.data.roll).transpose(0, 2, 1)

    def residual(self, p) -> np.ndarray:
        data_rows = ((self.predict(p) - self.data.mag) * self.sw[:, None]).ravel() / NOISE_UT
        m_upper = p[3:9]
        prior = np.concatenate([
            [(m_upper[:3].sum() / 3.0 - 1.0) / PRIOR_GAIN],  # overall gain: trace(M) = 3
            (m_upper - [1, 1, 1, 0, 0, 0]) / self.soft_sigma,
            [p[12] / self.kappa_sigma],
            p[_N_BASE:] / PRIOR_FOURIER_UT,
        ])
        return np.concatenate([data_rows, prior])

    def jacobian(self, p) -> np.ndarray:
        """d residual / d params, analytic (d R^T v / d psi = R^T (v_E, -v_N, 0))."""
        h, m, psi0, big_h, big_v, kappa, fourier = self.unpack(p)
        d = self.data
        n = len(d)
        psi = self.heading(p)
        basis = fourier_basis(psi)
        nav = self.nav_field(p, psi)
        d_nav = np.zeros_like(nav)  # dB/dpsi of the Fourier terms
        for k in range(1, N_HARMONICS + 1):
            c, s_ = fourier[:, 2 * k - 2], fourier[:, 2 * k - 1]
            d_nav += k * (np.outer(-np.sin(k * psi), c) + np.outer(np.cos(k * psi), s_))
        turn = np.column_stack([nav[:, 1], -nav[:, 0], np.zeros(n)]) + d_nav
        rt = self._body_from_nav(psi)
        body = np.einsum("kij,kj->ki", rt, nav)
        unit = [rt[:, :, i] @ m for i in range(3)]  # R^T e_i, through M
        d_psi = np.einsum("kij,kj->ki", rt, turn) @ m
        n_par = len(p)
        jac = np.zeros((n, 3, n_par))
        jac[:, :, :3] = np.eye(3)
        for col, (i, j) in enumerate(zip(*_IU)):
            jac[:, i, 3 + col] += body[:, j]
            if i != j:
                jac[:, j, 3 + col] += body[:, i]
        jac[:, :, 9] = d_psi
        jac[:, :, 10] = unit[0]
        jac[:, :, 11] = unit[2]
        jac[:, :, 12] = d_psi * d.yaw[:, None]
        for comp in range(3):
            for k in range(basis.shape[1]):
                jac[:, :, _N_BASE + comp * basis.shape[1] + k] = unit[comp] * basis[:, k:k + 1]
        jac *= (self.sw / NOISE_UT)[:, None, None]
        prior = np.zeros((1 + 6 + 1 + n_par - _N_BASE, n_par))
        prior[0, 3:6] = 1.0 / (3.0 * PRIOR_GAIN)
        prior[1:7, 3:9] = np.diag(1.0 / self.soft_sigma)
        prior[7, 12] = 1.0 / self.kappa_sigma
        prior[8:, _N_BASE:] = np.eye(n_par - _N_BASE) / PRIOR_FOURIER_UT
        return np.vstack([jac.reshape(3 * n, n_par), prior])


def start_params(data: FitData) -> np.ndarray:
    """Start from the ellipsoid fit (flat-turn version on a flat turn) and the nav-frame mean of its field."""
    try:
        hard, soft = magnetometer_only_fit(data.mag, data.weight)
    except (QuadricFitError, ValueError, np.linalg.LinAlgError):
        hard = np.median(data.mag, axis=0)
        soft = np.eye(3) / float(np.median(np.linalg.norm(data.mag - hard, axis=1)))
    m = np.linalg.inv(soft)
    m *= 3.0 / np.trace(m)
    corrected = (data.mag - hard) @ np.linalg.inv(m).T
    # Rotating each corrected reading by the filter's attitude (yaw from 0) leaves the field turned by -psi0.
    nav = np.einsum("kij,kj->ki", attitude_matrices(data.yaw, data.pitch, data.roll), corrected)
    mean = np.average(nav, axis=0, weights=data.weight)
    psi0 = np.arctan2(-mean[1], mean[0])
    return np.concatenate([hard, m[_IU], [psi0, np.hypot(mean[0], mean[1]), mean[2], 0.0],
                           np.zeros(3 * 2 * N_HARMONICS)])


def solve(data: FitData, estimate_gyro_scale: bool = False, hold_soft: bool = False,
          hold_cross: bool = False) -> np.ndarray:
    """The fitted unknowns (`solve_on_budget`)."""
    return solve_on_budget(data, estimate_gyro_scale, hold_soft, hold_cross)[0]


def solve_on_budget(data: FitData, estimate_gyro_scale: bool = False, hold_soft: bool = False,
                    hold_cross: bool = False) -> tuple[np.ndarray, JointModel]:
    """The fitted unknowns for these readings, and the model over the readings they were fitted on: the reading
    budget (`magcal.fit.budget`: yaw bins on a level turn, equal-area cells of directions under 3-D motion, each
    kept reading spread in time), started from the closed-form magnetometer-only fit on it. Cauchy loss (strongly
    disturbed stretches of the turn stop pulling). hold_soft: the soft iron is held at identity (the motion does
    not determine it); hold_cross: only its gains are fitted, its cross terms held at 0 (a partial turn)."""
    sub = data.subset(budget.choose(data, flat=spread_ratio(data.mag) < MIN_SPREAD_RATIO))
    soft_sigma = np.full(6, HELD_SOFT if hold_soft else PRIOR_SOFT)
    if hold_cross:
        soft_sigma[3:] = HELD_SOFT
    model = JointModel(sub, PRIOR_KAPPA if estimate_gyro_scale else FIXED_KAPPA, soft_sigma)
    start = start_params(sub)
    if hold_soft:
        start[3:9] = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    if hold_cross:
        start[6:9] = 0.0
    # Graduated non-convexity: the Cauchy cost has several minima on a disturbed turn, and which one a solver
    # falls into depends on its path; plain least squares first (convex near the start), then the loss's scale
    # stepped down to ROBUST_SCALE, follows the minimum that the readings as a whole support.
    p = start
    for scale in GRADUATED_SCALES:
        p = levenberg_marquardt(model.residual, model.jacobian, p, n_data=3 * len(sub), cauchy_scale=scale).x
    return p, model


def circle_headings(q: np.ndarray, p: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Heading (deg) that the calibration in `q` gives the readings the model `p` predicts, level, at headings
    `psi` (rad): how the calibration would serve every direction, the ones the turn did not reach included."""
    zeros = np.zeros(len(psi))
    nav = np.column_stack([np.full(len(psi), p[10]), zeros, np.full(len(psi), p[11])])
    reading = body_field(psi, zeros, zeros, nav) @ _sym(p[3:9]) + p[:3]
    corrected = (reading - q[:3]) @ np.linalg.inv(_sym(q[3:9])).T
    return np.degrees(np.arctan2(-corrected[:, 1], corrected[:, 0]))


def heading_uncertainty_deg(data: FitData, model: JointModel, p: np.ndarray, estimate_gyro_scale: bool) -> float:
    """1-sigma heading uncertainty (deg, RMS over a full level circle) of a partial turn's calibration, the largest
    of three estimates: the unknowns' covariance s^2 (J^T J)^-1 at the solution (s the data rows' robust spread)
    carried to the heading, which sees only the readings' noise; half the RMS difference between the
    calibrations fitted on the two halves of the turn (alternating 15-degree blocks, as the judge splits it),
    which sees what moves the fit from one part of the turn to another; and (in fit_from_data) the corrected
    heading's RMS disagreement with the gyro over the turn, which sees a bias the whole turn shares."""
    psi = np.radians(np.arange(0.0, 360.0, 5.0))
    jac = model.jacobian(p)
    resid = model.residual(p)[:3 * len(model.data)]
    s = max(1.4826 * float(np.median(np.abs(resid))), 1.0)
    cov = s**2 * np.linalg.pinv(jac.T @ jac)
    base = circle_headings(p, p, psi)
    grad = np.zeros((len(psi), len(p)))
    for i in range(9):  # the hard and soft iron: what the calibration keeps
        step = np.zeros(len(p))
        step[i] = 1e-6 * max(1.0, abs(p[i]))
        grad[:, i] = wrap_180(circle_headings(p + step, p, psi) - base) / step[i]
    noise = float(np.sqrt(np.mean(np.maximum(np.einsum("ki,ij,kj->k", grad, cov, grad), 0.0))))
    block = (np.floor(np.degrees(data.yaw - data.yaw.min()) / 15.0).astype(int)) % 2 == 0
    if block.sum() < 50 or (~block).sum() < 50:
        return noise
    halves = [solve(data.subset(part), estimate_gyro_scale, hold_cross=True) for part in (block, ~block)]
    split = float(np.sqrt(np.mean(wrap_180(circle_headings(halves[0], p, psi) - circle_headings(halves[1], p, psi))
                                  ** 2))) / 2.0
    return max(noise, split)


def direction_gaps(data: FitData):
    """The MotionCal gaps (`magcal.fit.coverage`) of readings spread in 3-D, around the closed-form
    magnetometer-only fit; None for readings in one plane (judged by their turn's coverage instead)."""
    if spread_ratio(data.mag) < MIN_SPREAD_RATIO:
        return None
    try:
        hard, soft = magnetometer_only_fit(data.mag, data.weight, refined=False)
    except (QuadricFitError, ValueError, np.linalg.LinAlgError):
        hard, soft = budget.bounding_centre(data.mag), np.eye(3)
    return gaps(field_directions(data, (data.mag - hard) @ soft.T))


@single_threaded_blas()
def fit_from_data(data: FitData, force: bool = False, estimate_gyro_scale: bool = False) -> FitResult:
    """estimate_gyro_scale: also fit the gyro's yaw scale error. Off by default: on one turn past world-fixed
    disturbances it trades off against them (docs/joint_fit.md); in a clean place it is well determined."""
    gates = Gates("joint", force)
    quality = {"n_mag": gates.readings(len(data))}
    quality.update(gates.motion(data, partial_turns=True))
    partial = bool(quality.get("partial_turn"))  # a partial level turn: hard iron and gains only (docs/fit_budget.md)
    # 3-D readings with too few directions for the soft iron (MotionCal's gate) determine the hard iron still,
    # with the gyro's rotations: fit that, with the soft iron held, and say so (what the motion supports).
    found = direction_gaps(data)
    uncovered = found is not None and not found.passes and flat_turn_readings(data) is None
    if found is not None:
        quality.update(direction_regions_empty=found.empty_share, direction_gap_error=found.gap_error)
        if found.occupied < MIN_REGIONS:
            gates.impossible(f"the board barely turned: the field was seen from {found.occupied} of MotionCal's 100 "
                             f"direction regions (at least {MIN_REGIONS} needed to tell the board's iron from the "
                             "field)")
        if uncovered:
            quality["soft_iron_held"] = 1.0
    p, fitted = solve_on_budget(data, estimate_gyro_scale, hold_soft=uncovered, hold_cross=partial)
    if partial:
        quality["heading_uncertainty_deg"] = heading_uncertainty_deg(data, fitted, p, estimate_gyro_scale)
    # None under 3-D motion, and on a partial turn (each of these reads the turn's whole circle): no consensus, no
    # closure, no deviation curve
    level = None if partial else flat_turn_readings(data)
    agreeing = consensus_step(data, p) if level is not None else None
    drift = turn_drift(data, p) if level is not None else None
    if drift is not None:  # take the gyro's drift out of the yaw and look for the consensus again
        data = FitData.build(data.t, data.mag, data.roll, data.pitch, data.yaw - drift * (data.t - data.t[0]))
        agreeing = consensus_step(data, p) or agreeing
        quality["gyro_drift_deg_per_min"] = float(np.degrees(drift) * 60.0)
    if agreeing is not None:
        quality["consensus_share"] = agreeing.share
    h, m, psi0, big_h, big_v, kappa, fourier = JointModel.unpack(p)
    soft = np.linalg.inv(m)
    det = np.linalg.det(soft)
    if not det > 0 or big_h <= 0:
        gates.impossible("the fitted soft iron mirrors the field or the horizontal field vanished")
    gain = float(np.cbrt(det))
    soft = soft / gain
    field = float(np.hypot(big_h, big_v)) * gain
    problems = matrix_bound_problems(soft, field)
    if abs(kappa) > MAX_KAPPA:
        problems.append(f"gyro yaw scale off by {100 * kappa:.0f}% (at most {100 * MAX_KAPPA:.0f}%)")
    quality["bound_problems"] = gates.bounds(problems)
    corrected = (data.mag - h) @ soft.T
    quality["field_spread"] = gates.field_steady(field_spread(corrected))

    model = JointModel(data)
    psi_deg = np.degrees(model.heading(p)) % 360.0
    raw_heading = heading_tilt(corrected, data.roll, data.pitch)
    deviation = (np.zeros(5) if level is None
                 else fit_deviation(raw_heading[level], psi_deg[level], data.weight[level]))
    cal = make_calibration(h, soft, deviation, "tilt", field, np.degrees(np.arctan2(big_v, big_h)), "joint", {})
    heading = apply_deviation(raw_heading, deviation)
    resid = model.predict(p) - data.mag
    quality.update(
        fit_rms_uT=float(np.sqrt(np.mean(resid**2))),
        est_heading_rms_deg=heading_rms_vs_gyro(heading, data.yaw, data.weight),
        gyro_scale_error=float(kappa),
        disturbance_uT=float(np.sqrt(np.sum(fourier**2) / 2.0)),
        start_heading_deg=float(np.degrees(psi0) % 360.0),
    )
    if partial:
        quality["heading_uncertainty_deg"] = max(quality["heading_uncertainty_deg"], quality["est_heading_rms_deg"])
    cal.quality = dict(quality)
    return FitResult(cal, data.t, heading, "joint", quality=quality, warnings=gates.warnings, gyro_heading=psi_deg)


def flat_turn_readings(data: FitData) -> np.ndarray | None:
    """The near-level readings (roll and pitch under DEVIATION_MAX_TILT_DEG) when they make most of the
    recording, i.e. it is a flat turn; None under 3-D motion.

    The deviation curve, the consensus and the closure all read the filter's yaw as the heading of a flat turn.
    Under full 3-D motion (a board tumbled in the hand) the Euler yaw is poor and the curve would fit that error
    instead: on BROAD trial 36 it took the next segment's heading error from 2.9° to 8.7°.
    """
    limit = np.radians(DEVIATION_MAX_TILT_DEG)
    level = (np.abs(data.roll) < limit) & (np.abs(data.pitch) < limit)
    if level.sum() < 50 or level.mean() < DEVIATION_MIN_LEVEL_FRACTION:
        return None
    return level


def consensus_step(data: FitData, p: np.ndarray):
    """Replace the hard iron, soft iron, start heading and field of `p` by the turn's consensus
    (magcal/fit/consensus.py); returns the Consensus, or None (p unchanged) when the turn has none."""
    sub = data.subset(budget.yaw_budget(data.yaw, per_cell=CONSENSUS_PER_BIN))
    sub.yaw = sub.yaw * (1.0 + p[12])  # the model's heading runs (1 + kappa) times the filter's yaw
    found = find_consensus(sub)
    if found is None:
        return None
    m = np.linalg.inv(found.soft_iron)
    gain = 3.0 / np.trace(m)  # the model keeps trace(M) = 3; the field scales the other way
    p[:3], p[3:9] = found.hard_iron, (m * gain)[_IU]
    p[9:12] = found.start_heading_rad, found.horizontal_uT / gain, found.vertical_uT / gain
    return found


def turn_drift(data: FitData, p: np.ndarray) -> float | None:
    """The gyro's yaw drift over the turn (rad/s, magcal/fit/closure.py), with the calibration in `p`."""
    corrected = (data.mag - p[:3]) @ np.linalg.inv(_sym(p[3:9])).T
    return drift_rate(data.t, data.yaw, heading_tilt(corrected, data.roll, data.pitch))
