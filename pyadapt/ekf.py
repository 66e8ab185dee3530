"""Gourdeau-Schwartz adaptive control with an extended Kalman filter (Sec. 5, Eqs. 13-14, 18-26).

The EKF estimates x = [q, qdot, theta] from position measurements only:
    x_hat' = f(x_hat, T) + K (y - H x_hat),   K = P H^T R^-1                   (25)
    P'     = F P + P F^T + Gw Q Gw^T - P H^T R^-1 H P                          (26)
with f from Eqs. (18)-(19), F = df/dx at (x_hat, T), Gw from Eq. (21), Q = blockdiag(Q1, Q2),
H = [I 0 0] (Eq. 24). R is the continuous-time measurement-noise *intensity* (Eqs. 25-26 are the
continuous-time filter; a per-sample variance sigma^2 at sample time Ts corresponds to the intensity
sigma^2 Ts).

Control, Eqs. (13)-(14), with the filter's estimates:
    T = M^(q_hat) (qdd_d + Kv (qdot_d - qdot_hat) + Kp (q_d - q_hat)) + C^(q_hat, qdot_hat) qdot_hat
        + G^(q_hat),  all at theta_hat.

State z = [x_hat (2n+p), P (row-major, (2n+p)^2)]. After every step P is replaced by (P + P^T)/2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controller import Controller, parameter_scale, per_item


@dataclass
class EKFConfig:
    kp: float | list = 4.0
    kd: float | list = 4.0
    R: float | list = 1e-4          # measurement-noise intensity, per joint (Sec. 5.1)
    Q1: float | list = 1e-2         # input-disturbance intensity, per joint
    Q2: float | list = 2.5e-3       # parameter-variation intensity, per parameter
    P0: list | None = None          # default: 1e-4 for q and qd, 1e-2 for theta (Sec. 5.1)
    R_kind: str = "intensity"       # "intensity" or "variance" (per sample: intensity R * Ts)
    Ts: float = 1e-3                # used only to convert a per-sample variance
    scale_by_initial: bool = False  # Q2_i and P0 of theta_i times theta0_i^2 (parameter_scale)


class EKF(Controller):
    name = "ekf"

    def __init__(self, model, config: EKFConfig = EKFConfig(), theta0=None):
        self.cfg = config
        n, p = model.n, model.p
        self.kp, self.kv = per_item(config.kp, n), per_item(config.kd, n)
        if config.R_kind not in ("intensity", "variance"):
            raise ValueError(f"ekf.R_kind must be 'intensity' or 'variance', got {config.R_kind!r}")
        R = per_item(config.R, n) * (config.Ts if config.R_kind == "variance" else 1.0)
        self.R_inv = 1.0 / R
        self.theta0 = model.theta_initial if theta0 is None else np.asarray(theta0, float)
        scale = parameter_scale(self.theta0, config.scale_by_initial)
        self.Q = np.diag(np.concatenate([per_item(config.Q1, n), per_item(config.Q2, p) * scale]))
        self.nx = 2 * n + p
        P0 = config.P0 if config.P0 is not None else [1e-4] * (2 * n) + [1e-2] * p
        P0 = per_item(P0, self.nx)
        P0[2 * n:] *= scale
        self.P0 = np.diag(P0)
        super().__init__(model)

    def initial_state(self, y0=None, ref0=None):
        q0 = np.zeros(self.n) if y0 is None else np.asarray(y0, float)
        x0 = np.concatenate([q0, np.zeros(self.n), self.theta0])
        return np.concatenate([x0, self.P0.ravel()])

    def _split(self, z):
        nx = self.nx
        return z[:nx], z[nx:].reshape(nx, nx)

    def torque(self, z, meas, ref):
        n = self.n
        x, _ = self._split(z)
        q, qd, theta = x[:n], x[n:2 * n], x[2 * n:]
        v = ref.qdd + self.kv * (ref.qd - qd) + self.kp * (ref.q - q)   # Eq. (14)
        return self.model.mass_matrix(q, theta) @ v + self.model.bias(q, qd, theta)  # Eq. (13)

    def derivative(self, z, meas, ref, T):
        n = self.n
        x, P = self._split(z)
        PHt = P[:, :n]                       # P H^T with H = [I 0 0]
        K = PHt * self.R_inv                 # P H^T R^-1 (R diagonal)
        f, F, Gw = self.model.ekf_model(x, T)
        dx = f + K @ (meas.q - x[:n])                                           # Eq. (25)
        dP = F @ P + P @ F.T + Gw @ self.Q @ Gw.T - K @ PHt.T                   # Eq. (26)
        return np.concatenate([dx, dP.ravel()])

    def discrete_update(self, z):
        x, P = self._split(z)
        return np.concatenate([x, (0.5 * (P + P.T)).ravel()])

    def estimates(self, z):
        n = self.n
        x, P = self._split(z)
        return {"q_hat": x[:n], "qd_hat": x[n:2 * n], "theta_hat": x[2 * n:], "P": P}
