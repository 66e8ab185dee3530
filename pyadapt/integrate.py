"""Time stepping of the plant and the controllers.

* ``rk4_step``: one classical Runge-Kutta step, the integrator of the plant and of the
  controllers' default ``integrator = "rk4"`` (the paper's continuous-time laws);
* ``observer_zoh``: the exact zero-order-hold discretisation of the per-joint linear observers
  (Lee-Khalil's Eqs. 11-12 and Craig's Eq. 17), used by ``integrator = "discrete"``.
Both are mirrored in C (csrc/pa_step.h: rk4, observer_zoh).
"""
from __future__ import annotations

import numpy as np

EXPM_TERMS = 16        # Taylor terms after scaling to norm <= 1/2: truncation < 1e-19


def rk4_step(f, t, x, h):
    """One RK4 step of x' = f(t, x) from t to t + h."""
    k1 = f(t, x)
    k2 = f(t + 0.5 * h, x + (0.5 * h) * k1)
    k3 = f(t + 0.5 * h, x + (0.5 * h) * k2)
    k4 = f(t + h, x + h * k3)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def expm_small(X):
    """e^X of a small square matrix by scaling and squaring of a Taylor series (Horner form):
    X / 2^s with ||X / 2^s||_inf <= 1/2, EXPM_TERMS terms, then s squarings (as pa_expm4)."""
    X = np.asarray(X, float)
    norm = float(np.abs(X).sum(axis=1).max())
    s = 0
    while norm > 0.5 and s < 60:
        norm *= 0.5
        s += 1
    Y = X * 0.5 ** s
    eye = np.eye(X.shape[0])
    E = eye.copy()
    for k in range(EXPM_TERMS, 0, -1):
        E = eye + (Y @ E) / k
    for _ in range(s):
        E = E @ E
    return E


def observer_zoh(g1, g2, h):
    """Per joint (Phi, Gamma) of the observer a' = b + g1 (m - a), b' = g2 (m - a) + u with the
    measurement term m and the input u held over h: [a, b]_{k+1} = Phi [a, b]_k + Gamma [m, u]_k
    exactly. Returns arrays of shape (n, 2, 2).

    The exponential is taken in the time tau = t / h and the scaled velocity h b, where the
    matrix [[-g1 h, 1], [-g2 h^2, 0]] is O(1) for any sensible gains (eps ~ Ts gives g1 h ~ 1,
    g2 h^2 ~ 1); in t and b its entries would span six decades."""
    g1, g2 = np.broadcast_arrays(np.asarray(g1, float), np.asarray(g2, float))
    n = g1.size
    Phi, Gam = np.empty((n, 2, 2)), np.empty((n, 2, 2))
    for i in range(n):
        al, be = g1.flat[i] * h, g2.flat[i] * h * h
        X = np.zeros((4, 4))
        X[0, :] = [-al, 1.0, al, 0.0]          # [[A, B], [0, 0]] with inputs (m, h^2 u)
        X[1, :] = [-be, 0.0, be, 1.0]
        E = expm_small(X)
        # back to (a, b) and (m, u): the scaled b is h b, the scaled u is h^2 u
        Phi[i] = [[E[0, 0], E[0, 1] * h], [E[1, 0] / h, E[1, 1]]]
        Gam[i] = [[E[0, 2], E[0, 3] * h * h], [E[1, 2] / h, E[1, 3] * h]]
    return Phi, Gam


def observer_advance(Phi, Gam, a, b, m, u, accept, h):
    """One sample of the discretised observer (observer_zoh): the new (a, b). With `accept`
    given (Craig), a joint whose sample was rejected has no innovation: it runs on its model,
    a' = b, b' = u (the double integrator's exact step), not pulled toward its frozen
    prediction. (Lee-Khalil passes None: its observer state is the tracking error, and the
    pull toward the frozen error is the blind joint following the reference.)"""
    a_new = Phi[:, 0, 0] * a + Phi[:, 0, 1] * b + Gam[:, 0, 0] * m + Gam[:, 0, 1] * u
    b_new = Phi[:, 1, 0] * a + Phi[:, 1, 1] * b + Gam[:, 1, 0] * m + Gam[:, 1, 1] * u
    if accept is not None and not np.all(accept):
        a_new = np.where(accept, a_new, a + h * b + (0.5 * h * h) * u)
        b_new = np.where(accept, b_new, b + h * u)
    return a_new, b_new
