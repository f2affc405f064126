"""Kalman smoothers (forward filter + Rauch-Tung-Striebel pass) of a direction that drifts slowly in the gyro frame."""

from __future__ import annotations

import numpy as np


def smooth_random_walk(z: np.ndarray, var: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Kalman smoother (forward filter + Rauch-Tung-Striebel pass) of a 3-vector that walks randomly.

    z (N, 3) measurements (rows with var = inf are not measurements), var (N,) their variance per component,
    q (N,) process variance added before each row. The three components share their gains, so the variances
    run once in a scalar loop and the vector recursions run per component. Returns the smoothed (N, 3).
    """
    n = len(z)
    valid = np.isfinite(var)
    first = int(np.argmax(valid))
    if not valid.any():
        raise ValueError("no measurement to smooth")
    gains, pred_var, filt_var = _gains(var.tolist(), q.tolist(), valid.tolist(), first)
    # back gain A_k = P_k / (P_k + q_{k+1}); the forward recursion is x_k = x_{k-1} + K_k (z_k - x_{k-1})
    a_back = [f / p for f, p in zip(filt_var[:-1], pred_var[1:])]
    out = np.empty((n, 3))
    zz = np.where(valid[:, None], z, 0.0)
    for c in range(3):
        x = float(zz[first, c])
        xs = []
        for k_gain, zc in zip(gains, zz[:, c].tolist()):
            x += k_gain * (zc - x)
            xs.append(x)
        for k in range(n - 2, -1, -1):
            xs[k] += a_back[k] * (xs[k + 1] - xs[k])
        out[:, c] = xs
    return out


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
    var_l, q_l, a_l, qc_l, ok_l = var.tolist(), q.tolist(), a.tolist(), qc.tolist(), valid.tolist()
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
    back = []
    for k in range(n - 1):
        fnn, fnc, fcc = filt[k]
        ann, anc, acc = pred[k + 1]
        ak = a_l[k + 1]
        det = ann * acc - anc * anc
        inn, inc, icc = acc / det, -anc / det, ann / det
        # P_f F^T = [[fnn, fnc*a], [fnc, fcc*a]]
        m00, m01, m10, m11 = fnn, fnc * ak, fnc, fcc * ak
        back.append((m00 * inn + m01 * inc, m00 * inc + m01 * icc, m10 * inn + m11 * inc, m10 * inc + m11 * icc))
    out = np.empty((n, 3))
    zz = np.where(valid[:, None], z, 0.0)
    first = int(np.argmax(valid))
    for comp in range(3):
        xn, xc = float(zz[first, comp]), 0.0
        xf, xp = [], []
        for (kn, kc), ak, zc in zip(gains, a_l, zz[:, comp].tolist()):
            xc = ak * xc
            xp.append((xn, xc))
            innovation = zc - xn - xc
            xn, xc = xn + kn * innovation, xc + kc * innovation
            xf.append((xn, xc))
        sn, sc = xf[-1]
        res = [0.0] * n
        res[-1] = sn
        for k in range(n - 2, -1, -1):
            c00, c01, c10, c11 = back[k]
            pn, pc = xp[k + 1]
            fn, fc = xf[k]
            dn, dc = sn - pn, sc - pc
            sn, sc = fn + c00 * dn + c01 * dc, fc + c10 * dn + c11 * dc
            res[k] = sn
        out[:, comp] = res
    return out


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

