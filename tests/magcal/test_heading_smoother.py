"""The heading filter's vectorised recursions against plain sequential ones written out here."""

import numpy as np
import pytest

from magcal.heading.frames import hamilton, integrate_gyro
from magcal.heading.smoother import smooth_random_walk, smooth_with_orientation_error


def sequential_random_walk(z, var, q):
    """Textbook Kalman filter + RTS smoother of a random walk, one component at a time."""
    n = len(z)
    x, p = np.zeros((n, 3)), np.zeros(n)
    x_pred, p_pred = np.zeros((n, 3)), np.zeros(n)
    first = int(np.argmax(np.isfinite(var)))
    xk, pk = z[first].copy(), 1e12
    for k in range(n):
        x_pred[k], p_pred[k] = xk, pk + q[k]
        if np.isfinite(var[k]):
            g = p_pred[k] / (p_pred[k] + var[k])
            xk, pk = xk + g * (z[k] - xk), (1 - g) * p_pred[k]
        else:
            pk = p_pred[k]
        x[k], p[k] = xk, pk
    s = x.copy()
    for k in range(n - 2, -1, -1):
        s[k] = x[k] + p[k] / p_pred[k + 1] * (s[k + 1] - x_pred[k + 1])
    return s


def sequential_orientation_error(z, var, q, a, qc, c_var):
    """Textbook two-state (x, c) Kalman filter + RTS smoother with numpy matrices."""
    n = len(z)
    h = np.array([[1.0, 1.0]])
    first = int(np.argmax(np.isfinite(var)))
    xk, pk = np.vstack([z[first], np.zeros(3)]), np.diag([1e6, c_var])
    xs, ps, xps, pps = [], [], [], []
    for k in range(n):
        f = np.diag([1.0, a[k]])
        xk, pk = f @ xk, f @ pk @ f.T + np.diag([q[k], qc[k]])
        xps.append(xk), pps.append(pk)
        if np.isfinite(var[k]):
            gain = pk @ h.T / (h @ pk @ h.T + var[k])
            xk, pk = xk + gain @ (z[k][None, :] - h @ xk), (np.eye(2) - gain @ h) @ pk
        xs.append(xk), ps.append(pk)
    s = xs[-1]
    out = [s]
    for k in range(n - 2, -1, -1):
        f = np.diag([1.0, a[k + 1]])
        c = ps[k] @ f.T @ np.linalg.inv(pps[k + 1])
        s = xs[k] + c @ (s - xps[k + 1])
        out.append(s)
    return np.array([o[0] for o in out[::-1]])


@pytest.fixture
def measurements():
    rng = np.random.default_rng(3)
    n = 600
    truth = np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0) + np.array([0.3, -0.2, 0.9])
    var = rng.uniform(0.001, 0.05, size=n)
    var[rng.random(n) < 0.2] = np.inf  # rows without a measurement
    var[:5] = np.inf  # the state starts after the first measurement
    z = truth + rng.normal(size=(n, 3)) * np.sqrt(np.where(np.isfinite(var), var, 1.0))[:, None]
    return z, var, np.full(n, 1e-4), rng


def test_random_walk_smoother_matches_the_sequential_one(measurements):
    z, var, q, _ = measurements
    np.testing.assert_allclose(smooth_random_walk(z, var, q), sequential_random_walk(z, var, q), atol=1e-9)


def test_orientation_error_smoother_matches_the_sequential_one(measurements):
    z, var, q, rng = measurements
    a = np.exp(-rng.uniform(0.0, 0.3, size=len(z)))  # still rows (a = 1) and turning ones
    a[100:200] = 1.0
    c_var = 0.01
    qc = c_var * (1 - a**2)
    np.testing.assert_allclose(smooth_with_orientation_error(z, var, q, a, qc, c_var),
                               sequential_orientation_error(z, var, q, a, qc, c_var), atol=1e-8)


def test_gyro_integration_matches_the_sequential_product():
    rng = np.random.default_rng(4)
    w = rng.normal(scale=2.0, size=(1000, 3))
    dt = np.full(999, 0.01)
    q = integrate_gyro(w, dt)
    expected = [np.array([1.0, 0.0, 0.0, 0.0])]
    for k in range(999):
        mid = 0.5 * (w[k] + w[k + 1])
        angle = np.linalg.norm(mid) * dt[k]
        step = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * mid / np.linalg.norm(mid)])
        expected.append(hamilton(expected[-1][None, :], step[None, :])[0])
    np.testing.assert_allclose(q, np.array(expected), atol=1e-10)
