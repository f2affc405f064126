"""Levenberg-Marquardt for the fits' small nonlinear least-squares problems, with an optional Cauchy loss.

Written by hand, not scipy.optimize.least_squares, for start-up time: importing scipy.optimize takes 0.5-1 s on
the 2-core machine the speed targets are measured on (bench/fit.py), which is the whole of `magcal fit`'s 1 s
budget, while every problem here is small and dense (at most 13 unknowns over a reading budget of a few hundred
readings, `magcal.fit.budget`), so the normal equations are a 13 x 13 solve. It is the same method as MINPACK's
lmder and ArduPilot's CompassCalibrator (its two LM stages): a damped Gauss-Newton step (J^T J + lambda D) dx =
-J^T r with D = diag(J^T J) (Marquardt's scaling, so units do not matter), lambda lowered after a step that lowers
the cost and raised after one that does not.

The robust loss is scipy's "cauchy", rho(z) = c^2 ln(1 + (r / c)^2), on the data rows only (the rows after
`n_data` are Gaussian priors and stay quadratic). Each step scales the rows by the loss's first and second
derivatives (`_robust_scaling`, as scipy does), and is accepted only if it lowers the robust cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_ITERATIONS = 100  # a problem the readings do not determine (a fold of a patchy motion) stops here
FTOL = 1e-8  # relative cost decrease below which the fit has converged (scipy's default ftol)
UNDAMPED = 1e-2  # damping (relative to diag(J^T J)) below which a step is nearly Gauss-Newton's
XTOL = 1e-8  # relative step size below which the fit has converged (scipy's default xtol)


@dataclass
class Solution:
    x: np.ndarray
    fun: np.ndarray  # the residual at x (unweighted)
    cost: float  # the (robust) cost at x
    iterations: int
    converged: bool


def _cost(r: np.ndarray, n_data: int, scale: float | None) -> float:
    if scale is None:
        return float(r @ r)
    data, prior = r[:n_data], r[n_data:]
    return float(scale**2 * np.sum(np.log1p((data / scale) ** 2)) + prior @ prior)


def _robust_scaling(r: np.ndarray, n_data: int, scale: float | None):
    """Row scales (for J, for r) that turn the Cauchy cost's gradient and second-order Gauss-Newton Hessian into a
    plain least-squares step (Triggs et al., "Bundle adjustment: a modern synthesis", sec. 4.3; scipy's
    least_squares does the same): J -> sqrt(rho' + 2 rho'' r^2) J, r -> rho' / sqrt(...) r, with rho' and rho''
    the loss's derivatives in z = r^2. None without a loss."""
    if scale is None:
        return None
    z = (r[:n_data] / scale) ** 2
    rho1 = 1.0 / (1.0 + z)
    rho2 = -(rho1**2) / scale**2
    j_scale = np.ones(len(r))
    r_scale = np.ones(len(r))
    j_data = np.sqrt(np.maximum(rho1 + 2.0 * rho2 * r[:n_data] ** 2, np.finfo(float).eps))
    j_scale[:n_data] = j_data
    r_scale[:n_data] = rho1 / j_data
    return j_scale, r_scale


def levenberg_marquardt(residual, jacobian, x0, *, n_data: int | None = None, cauchy_scale: float | None = None,
                        max_iterations: int = MAX_ITERATIONS) -> Solution:
    """Minimise sum rho(residual(x)) from x0; `jacobian(x)` is d residual / dx (analytic, from the model).

    n_data: how many leading rows are data (the robust loss applies to them; None: all rows).
    cauchy_scale: None for plain least squares, else the Cauchy loss's scale c in residual units.
    """
    x = np.array(x0, dtype=float)
    r = residual(x)
    n_data = len(r) if n_data is None else n_data
    cost = _cost(r, n_data, cauchy_scale)
    lam = 1e-3
    converged = False
    iteration = 0
    for iteration in range(1, max_iterations + 1):
        jac = jacobian(x)
        scaling = _robust_scaling(r, n_data, cauchy_scale)
        jw, rw = (jac, r) if scaling is None else (jac * scaling[0][:, None], r * scaling[1])
        normal = jw.T @ jw
        gradient = jw.T @ rw
        diag = np.maximum(np.diag(normal), 1e-12 * max(float(np.max(np.diag(normal))), 1e-300))
        improved = False
        for _ in range(30):  # raise the damping until a step lowers the cost
            try:
                step = -np.linalg.solve(normal + lam * np.diag(diag), gradient)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            candidate = x + step
            r_new = residual(candidate)
            cost_new = _cost(r_new, n_data, cauchy_scale)
            if np.isfinite(cost_new) and cost_new <= cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            converged = True  # no step lowers the cost: a minimum to machine precision
            break
        small_step = np.linalg.norm(step) <= XTOL * (np.linalg.norm(x) + XTOL)
        small_gain = cost - cost_new <= FTOL * max(cost, 1e-300)
        # A heavily damped step is short and gains little wherever it is taken: only a nearly undamped
        # (Gauss-Newton) step that gains nothing shows a minimum.
        near_gauss_newton = lam <= UNDAMPED
        x, r, cost = candidate, r_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        if near_gauss_newton and (small_step or small_gain):
            converged = True
            break
    return Solution(x, r, cost, iteration, converged)
