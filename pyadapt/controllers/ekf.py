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

State z = [x_hat (2n+p), P (row-major, (2n+p)^2)]. After every step P is replaced by (P + P^T)/2
and theta_hat is clipped to its bounds (a projection of the estimate onto the box). A rejected
measurement row (the gate of `pyadapt.controllers.base`) carries no information: R^-1 = 0 there. The
innovation gate accepts the rows when nu^T S^-1 nu <= gate_chi2 with nu = y - q_hat and
S = P_qq + R / Ts (R / Ts: the per-sample variance of the intensity R). After every step P is
checked for positive definiteness (PA_WARN_COVARIANCE, counted in cov_events; with
pd_check_every = k > 1 fully on every k-th sample, in between only finite with a positive
diagonal); after more than reinit_after such steps in a row P is re-initialised from P0.

integrator = "discrete": the discrete-time EKF with the same tuning, one model evaluation per
sample. The state holds the prediction x_k|k-1, P_k|k-1 (the torque of sample k is computed
from it, before the update, as the RK4 form computes it from z_k). With the accepted rows A,
the per-sample variance R_d = R / Ts and nu = y_A - q_hat_A:
    update   S = P_AA + R_d,  K = P_:A S^-1,  x+ = x + K nu,  P+ = P - K P_A:
    predict  x_k+1 = x+ + Ts f(x+, T_k),  P_k+1 = Phi P+ Phi^T + Ts Gw Q Gw^T,  Phi = I + Ts F
(f, F, Gw at (x+, T_k); frozen adaptation: theta+ = theta).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pyadapt.controllers.base import (Controller, check_count, check_theta0, parameter_scale,
                                     per_item, renamed_keys, servo_acceleration)
from pyadapt.model import chol_solve, cholesky
from pyadapt.status import PA_OK, PA_WARN_COVARIANCE


@renamed_keys
@dataclass
class EKFConfig:
    kp: float | list = 4.0
    kv: float | list = 4.0          # Kv of Eq. (14)
    R: float | list = 1e-4          # measurement-noise intensity, per joint (Sec. 5.1)
    Q1: float | list = 1e-2         # input-disturbance intensity, per joint
    Q2: float | list = 2.5e-3       # parameter-variation intensity, per parameter
    P0: list | None = None          # default: 1e-4 for q and qd, 1e-2 for theta (Sec. 5.1)
    R_kind: str = "intensity"       # "intensity" or "variance" (per sample: intensity R * Ts)
    Ts: float = 1e-3                # used only to convert a per-sample variance
    scale_by_initial: bool = False  # Q2_i and P0 of theta_i times theta0_i^2 (parameter_scale)
    y_min: float | list = 0.0       # plausible measurement range (y_min == y_max: none)
    y_max: float | list = 0.0
    y_jump: float | list = 0.0      # largest accepted |y - predicted position| (0: no check)
    y_stuck: float | list = 0.0     # stuck: y unchanged while q_d moved more than this
    reinit_after: int = 500         # rejections (or failed steps) in a row before re-init
    gate_chi2: float = 0.0          # innovation gate on nu^T S^-1 nu (0: off)
    pd_check_every: int = 0         # full PD check of P every k samples (<= 1: every sample)
    integrator: str = "rk4"         # "rk4" (Eqs. 25-26) or "discrete" (discrete_step)


class EKF(Controller):
    name = "ekf"

    def __init__(self, model, config: EKFConfig = EKFConfig(), theta0=None):
        self.cfg = config
        n, p = model.n, model.p
        self.kp, self.kv = per_item(config.kp, n), per_item(config.kv, n)
        if config.R_kind not in ("intensity", "variance"):
            raise ValueError(f"ekf.R_kind must be 'intensity' or 'variance', got {config.R_kind!r}")
        self.R = per_item(config.R, n) * (config.Ts if config.R_kind == "variance" else 1.0)
        self.R_inv = 1.0 / self.R
        self.theta0 = model.theta_initial if theta0 is None else np.asarray(theta0, float)
        scale = parameter_scale(self.theta0, config.scale_by_initial)
        self.Q = np.diag(np.concatenate([per_item(config.Q1, n), per_item(config.Q2, p) * scale]))
        self.nx = 2 * n + p
        P0 = config.P0 if config.P0 is not None else [1e-4] * (2 * n) + [1e-2] * p
        P0 = per_item(P0, self.nx)
        P0[2 * n:] *= scale
        self.P0 = np.diag(P0)
        self.lower, self.upper = model.bounds[:, 0], model.bounds[:, 1]
        check_theta0(self.theta0, self.lower, self.upper, model.physical)
        if not np.isfinite(config.gate_chi2):
            raise ValueError(f"gate_chi2 must be finite, got {config.gate_chi2!r}")
        check_count("pd_check_every", config.pd_check_every, 0)
        self.guarded = True
        self.theta_at = 2 * n
        self.cov_events = self.cov_run = 0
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
        v = servo_acceleration(self.kp, self.kv, ref, q, qd)            # Eq. (14)
        return self.model.computed_torque(q, qd, theta, v)              # Eq. (13)

    def derivative(self, z, meas, ref, T):
        """The filter, Eqs. (25)-(26), with H = [I 0 0] of Eq. (24) (P H^T = the first n columns
        of P) and f, F, Gw of Eqs. (18)-(21) from `RobotModel.ekf_model`."""
        n = self.n
        x, P = self._split(z)
        PHt = P[:, :n]                       # P H^T with H = [I 0 0]
        rinv = self.R_inv if meas.accept is None else np.where(meas.accept, self.R_inv, 0.0)
        K = PHt * rinv                       # P H^T R^-1 (R diagonal)
        f, F, Gw = self.model.ekf_model(x, T)
        if not np.all(np.isfinite(f)):
            raise FloatingPointError("non-finite EKF model")
        dx = f + K @ (meas.q - x[:n])                                           # Eq. (25)
        if meas.frozen:
            dx[2 * n:] = 0.0
        dP = F @ P + P @ F.T + Gw @ self.Q @ Gw.T - K @ PHt.T                   # Eq. (26)
        return np.concatenate([dx, dP.ravel()])

    def discrete_step(self, z, meas, ref, T, Ts):
        """One measurement update and one prediction (module docstring)."""
        n, nx = self.n, self.nx
        x, P = self._split(z)
        x, P = x.copy(), P.copy()
        idx = np.arange(n) if meas.accept is None else np.nonzero(meas.accept)[0]
        if idx.size:
            S = P[np.ix_(idx, idx)] + np.diag(self.R[idx] / Ts)
            W = chol_solve(cholesky(S), P[idx, :])          # S^-1 P_A: = K^T
            dx = W.T @ (meas.q[idx] - x[idx])
            if meas.frozen:
                dx[2 * n:] = 0.0
            x = x + dx
            P = P - P[:, idx] @ W
        f, F, Gw = self.model.ekf_model(x, T)
        if not np.all(np.isfinite(f)):
            raise FloatingPointError("non-finite EKF model")
        Phi = np.eye(nx) + Ts * F
        P = Phi @ P @ Phi.T + Ts * (Gw @ self.Q @ Gw.T)
        return np.concatenate([x + Ts * f, P.ravel()])

    def discrete_update(self, z):
        x, P = self._split(z)
        x = x.copy()
        x[2 * self.n:] = np.clip(x[2 * self.n:], self.lower, self.upper)
        return np.concatenate([self.keep_physical(x), (0.5 * (P + P.T)).ravel()])

    resync = False   # its covariance grew over the rejections: the gain already trusts y
    law_torque = False   # its model takes the applied (saturated) torque

    def _reset_covariance(self, z, r):
        """State r's row and column of P (a view into z) := zero, P0_r on the diagonal."""
        P = z[self.nx:].reshape(self.nx, self.nx)
        P[r, :] = 0.0
        P[:, r] = 0.0
        P[r, r] = self.P0[r, r]

    def reinit_joint(self, z, i, y, ref):
        z[i] = y
        self._reset_covariance(z, i)

    def follow_reference(self, z, i, pos, ref):
        super().follow_reference(z, i, pos, ref)
        self._reset_covariance(z, i)
        self._reset_covariance(z, self.n + i)

    def restart(self, z, ypos, ref, theta):
        return np.concatenate([ypos, ref.qd, theta, self.P0.ravel()])

    def gate(self, z, y, yhat, accept, Ts):
        if not self.cfg.gate_chi2 > 0:
            return True
        idx = np.nonzero(accept)[0]
        if idx.size == 0:
            return True
        _, P = self._split(z)
        S = P[np.ix_(idx, idx)] + np.diag(self.R[idx] / Ts)
        nu = y[idx] - yhat[idx]
        try:
            w = chol_solve(cholesky(S), nu)
        except np.linalg.LinAlgError:
            return True                      # no usable S: no gate (as the C)
        return bool(nu @ w <= self.cfg.gate_chi2)

    def after_step(self, status):
        """P positive definite? Counted; P re-initialised after reinit_after in a row. With
        pd_check_every = k > 1 the full check runs on every k-th sample, and in between only
        P finite with a positive diagonal (csrc/pa_ekf.h gives the reason)."""
        P, every = self._split(self.z)[1], self.cfg.pd_check_every
        if every > 1 and self.steps % every != 0:
            ok = np.all(np.isfinite(P)) and np.all(np.diag(P) > 0)
        else:
            try:
                cholesky(P)
                ok = True
            except np.linalg.LinAlgError:
                ok = False
        if ok:
            self.cov_run = 0
            return status
        self.cov_events += 1
        self.cov_run += 1
        if self.cov_run > self.reinit_after:
            self.z = np.concatenate([self.z[:self.nx], self.P0.ravel()])
            self.cov_run = 0
            self.recoveries += 1
        return PA_WARN_COVARIANCE if status == PA_OK else status

    def _guard_reset(self, y0):
        super()._guard_reset(y0)
        self.cov_run = 0

    def estimates(self, z):
        n = self.n
        x, P = self._split(z)
        return {"q_hat": x[:n], "qd_hat": x[n:2 * n], "theta_hat": x[2 * n:], "P": P}
