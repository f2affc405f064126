"""Kalman smoothers (forward filter + Rauch-Tung-Striebel pass) of a direction that drifts slowly in the gyro frame."""

from __future__ import annotations

import numpy as np


def smooth_random_walk(z: np.ndarray, var: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Kalman smoother (forward filter + Rauch-Tung-Striebel pass) of a 3-vector that walks randomly.

    z (N, 3) measurements (rows with var = inf are not measurements), var (N,) their variance per component,
    q (N,) process variance added before each row. The three components share their gains, so the variances
    run once in a scalar loop and the state recursions run as scans over all three. Returns the smoothed (N, 3).
    """
    valid = np.isfinite(var)
    first = int(np.argmax(valid))
    if not valid.any():
        raise ValueError("no measurement to smooth")
    gains, pred_var, filt_var = _gains(var.tolist(), q.tolist(), valid.tolist(), first)
    # back gain A_k = P_k / (P_k + q_{k+1}); the forward recursion is x_k = x_{k-1} + K_k (z_k - x_{k-1})
    a_back = [f / p for f, p in zip(filt_var[:-1], pred_var[1:])]
    zz = np.where(valid[:, None], z, 0.0)
    gain = np.array(gains)
    # forward x_k = (1 - K_k) x_{k-1} + K_k z_k from x = z_first; back s_k = A_k s_{k+1} + (1 - A_k) x_k
    filtered = linear_scan(1.0 - gain, gain[:, None] * zz, zz[first])
    back = np.concatenate([np.array(a_back), [0.0]])
    return linear_scan(back[::-1], ((1.0 - back)[:, None] * filtered)[::-1], filtered[-1])[::-1]


def smooth_with_orientation_error(z, var, q, a, qc, c_var) -> np.ndarray:
    """Kalman smoother of a random-walk 3-vector seen through an error that depends on the board's orientation.

    The measurement is z_k = x_k + c_k + noise (variance var_k): x walks randomly in time (process variance q_k
    per row), c is the calibration's residual error, a stationary Gauss-Markov process over the angle the board
    turned (c_k = a_k c_{k-1} + w_k, a_k = exp(-dtheta_k / theta_c), var(w_k) = qc_k = c_var (1 - a_k^2)): it stays
    put while the board is still and changes as it turns. So a still board's readings tell how x drifts (the gyro
    bias) but not where x is, and only turning averages c out. Returns the smoothed x (N, 3); the components
    share their gains, so the 2x2 covariances run once in a scalar loop.
    """
    n = len(z)
    valid = np.isfinite(var)
    if not valid.any():
        raise ValueError("no measurement to smooth")
    var_l, q_l, a_l, qc_l, ok_l = var.tolist(), q.tolist(), np.asarray(a).tolist(), qc.tolist(), valid.tolist()
    pnn, pnc, pcc = 1e6, 0.0, c_var  # x unknown before the first measurement; c has its stationary variance
    gains, filt, pred = [], [], []
    for r, qk, ak, qck, ok in zip(var_l, q_l, a_l, qc_l, ok_l):
        # predict: x_n stays, c decays towards 0
        pnn, pnc, pcc = pnn + qk, ak * pnc, ak * ak * pcc + qck
        pred.append((pnn, pnc, pcc))
        if ok:
            s_ = pnn + 2.0 * pnc + pcc + r
            kn, kc = (pnn + pnc) / s_, (pnc + pcc) / s_
            # P = (I - K H) P_pred with H = [1, 1]
            pnn, pnc, pcc = pnn - kn * (pnn + pnc), pnc - kn * (pnc + pcc), pcc - kc * (pnc + pcc)
        else:
            kn = kc = 0.0
        gains.append((kn, kc))
        filt.append((pnn, pnc, pcc))
    # RTS back gains C_k = P_f[k] F^T P_pred[k+1]^-1, with F = diag(1, a_{k+1})
    fnn, fnc, fcc = np.array(filt[:-1]).T
    ann, anc, acc = np.array(pred[1:]).T
    ak = np.asarray(a, dtype=float)[1:]
    det = ann * acc - anc * anc
    inn, inc, icc = acc / det, -anc / det, ann / det
    m00, m01, m10, m11 = fnn, fnc * ak, fnc, fcc * ak  # P_f F^T = [[fnn, fnc*a], [fnc, fcc*a]]
    c = np.zeros((n, 2, 2))
    c[:-1, 0, 0], c[:-1, 0, 1] = m00 * inn + m01 * inc, m00 * inc + m01 * icc
    c[:-1, 1, 0], c[:-1, 1, 1] = m10 * inn + m11 * inc, m10 * inc + m11 * icc
    zz = np.where(valid[:, None], z, 0.0)
    first = int(np.argmax(valid))
    kn, kc = np.array(gains).T
    a_arr = np.asarray(a, dtype=float)
    # forward: X_k = (I - K H) F_k X_{k-1} + K z_k with X = [x, c], F_k = diag(1, a_k), H = [1, 1]
    m = np.empty((n, 2, 2))
    m[:, 0, 0], m[:, 0, 1] = 1.0 - kn, -kn * a_arr
    m[:, 1, 0], m[:, 1, 1] = -kc, (1.0 - kc) * a_arr
    b = np.stack([kn[:, None] * zz, kc[:, None] * zz], axis=1)  # (n, 2, 3)
    start = np.stack([zz[first], np.zeros(3)])
    filtered = matrix_scan(m, b, start)  # (n, 2, 3)
    # back: S_k = C_k S_{k+1} + (X_k - C_k F_{k+1} X_k), S_{n-1} = X_{n-1}
    f_next = np.ones((n, 2))
    f_next[:-1, 1] = a_arr[1:]
    predicted = filtered * f_next[:, :, None]  # F_{k+1} X_k
    offset = filtered - np.stack([c[:, 0, 0, None] * predicted[:, 0] + c[:, 0, 1, None] * predicted[:, 1],
                                  c[:, 1, 0, None] * predicted[:, 0] + c[:, 1, 1, None] * predicted[:, 1]], axis=1)
    smoothed = matrix_scan(c[::-1], offset[::-1], filtered[-1])[::-1]
    return smoothed[:, 0, :]


def _gains(var, q, valid, first):
    """Kalman gains and the predicted / filtered variances of the random walk (the state starts at row `first`)."""
    gains, pred, filt = [], [], []
    p = 1e12  # before the first measurement the state is unknown (the first measurement sets it)
    for k, (r, qk, ok) in enumerate(zip(var, q, valid)):
        p_pred = p + qk
        if ok:
            g = p_pred / (p_pred + r)
            p = (1.0 - g) * p_pred
        else:
            g = 0.0
            p = p_pred
        gains.append(g)
        pred.append(p_pred)
        filt.append(p)
    return gains, pred, filt



def linear_scan(a: np.ndarray, b: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """x_k = a_k x_{k-1} + b_k for every k, from x_{-1} = x0; a (N,), b (N, 3).

    A recursion in numpy instead of a Python loop: the pairs (a, b) compose associatively, so log2(N) doubling
    steps (Hillis-Steele) give every prefix; the a are in [0, 1], so the products only shrink.
    """
    a, b = a.astype(float).copy(), b.astype(float).copy()
    shift = 1
    while shift < len(a):
        b[shift:] += a[shift:, None] * b[:-shift]
        a[shift:] *= a[:-shift]
        shift *= 2
    return a[:, None] * x0 + b


def matrix_scan(m: np.ndarray, b: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """X_k = M_k X_{k-1} + B_k for every k, from X_{-1} = x0; m (N, 2, 2), b (N, 2, 3): `linear_scan` for 2x2."""
    m00, m01, m10, m11 = (m[:, i, j].copy() for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
    b0, b1 = b[:, 0].copy(), b[:, 1].copy()
    shift = 1
    while shift < len(m00):  # (M, B) after (M', B'): (M M', M B' + B), written out for 2x2 (einsum is slow here)
        p00, p01, p10, p11 = m00[shift:], m01[shift:], m10[shift:], m11[shift:]
        q00, q01, q10, q11 = m00[:-shift], m01[:-shift], m10[:-shift], m11[:-shift]
        c0, c1 = b0[:-shift], b1[:-shift]
        b0[shift:], b1[shift:] = (b0[shift:] + p00[:, None] * c0 + p01[:, None] * c1,
                                  b1[shift:] + p10[:, None] * c0 + p11[:, None] * c1)
        m00[shift:], m01[shift:], m10[shift:], m11[shift:] = (p00 * q00 + p01 * q10, p00 * q01 + p01 * q11,
                                                              p10 * q00 + p11 * q10, p10 * q01 + p11 * q11)
        shift *= 2
    return np.stack([m00[:, None] * x0[0] + m01[:, None] * x0[1] + b0,
                     m10[:, None] * x0[0] + m11[:, None] * x0[1] + b1], axis=1)
