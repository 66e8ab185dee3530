"""Lee-Khalil adaptive output feedback with a high-gain observer (paper Sec. 3, Eqs. 9-12).

State z = [x1_hat (n), x2_hat (n), theta_hat (p)] with x1 = e = q - q_d, x2 = de/dt.
From the observer, q_hat = q_d + x1_hat and qdot_hat = qdot_d + x2_hat.

Control, Eq. (9) with the observer's estimates replacing e, de/dt (Sec. 3):
    lambda   = lambda0 / (1 + ||x1_hat||)
    qdot_r   = qdot_hat - lambda x1_hat
    T        = M^(q_hat) qdd_d + C^(q_hat, qdot_r) qdot_d + G^(q_hat) - Kv x2_hat - Kp x1_hat
             = Y(q_hat, qdot_r, qdot_d, qdd_d) theta_hat - Kv x2_hat - Kp x1_hat
    T^s      = sat(T) at the controller's saturation level (prevents observer peaking)
(Kv is the paper's Kd: the config field is `kv`, as in the C core and Craig's Eq. (14).)
The C^(q, qdot_r) qdot_d term needs the Christoffel form of C (the paper's Eq. (3) is not it).

Adaptation with projection, Eq. (10): phi = -Y_r^T(q_hat, qdot_r, qdot_d, qdd_d) s,
s = x2_hat + lambda x1_hat, and per parameter
    gamma_i phi_i                           if a_i < th_i < b_i, or th_i >= b_i and phi_i <= 0,
                                            or th_i <= a_i and phi_i >= 0
    gamma_i (1 + (b_i - th_i)/delta) phi_i  if th_i >= b_i and phi_i > 0
    gamma_i (1 + (th_i - a_i)/delta) phi_i  if th_i <= a_i and phi_i < 0
which keeps theta_hat in [a_i - delta, b_i + delta].

High-gain observer, Eqs. (11)-(12), with x1 = y - q_d from the measured position y:
    x1_hat' = x2_hat + (L1/eps)(x1 - x1_hat)
    x2_hat' = (L2/eps^2)(x1 - x1_hat) - qdd_d
              + M^-1(q_hat) [T^s - C^(q_hat, qdot_hat) qdot_hat - G^(q_hat)]
(the estimated forward dynamics at theta_hat). As Eq. (12) writes T^s(x_hat, ..., theta_hat),
the observer is driven by the control law evaluated at its current state, also inside the
sampled-mode RK4 step (where the plant gets the torque held from the sample instant).

Full-state variant (baseline): x1 = q - q_d and x2 = qdot - qdot_d are measured and only the
parameters are integrated.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pyadapt.controllers.base import (Controller, Measurement, Reference, check_theta0, parameter_scale,
                         per_item, renamed_keys, saturate)


@renamed_keys
@dataclass
class LeeKhalilConfig:
    gamma: float | list = 1.0        # Gamma = diag(gamma) adaptation gain
    kp: float | list = 4.0
    kv: float | list = 4.0           # Kv (the paper's Kd) of Eq. (9)
    lambda0: float = 0.5             # unstated in the paper (see the reproduce sensitivity)
    epsilon: float = 1e-3            # observer gain parameter (Sec. 3.1)
    L1: float | list = 1.0           # L1 = diag, L2 = diag: A_bar Hurwitz
    L2: float | list = 1.0
    saturation: float | list = 150.0  # T^s level, Nm (unstated)
    delta: float = 0.05              # projection margin (unstated; keeps theta_hat >= a - delta > 0)
    full_state: bool = False         # baseline: true e, de/dt instead of the observer
    scale_by_initial: bool = False   # Gamma_i = gamma_i * theta0_i^2 (controller.parameter_scale)
    y_min: float | list = 0.0        # plausible measurement range (y_min == y_max: none)
    y_max: float | list = 0.0
    y_jump: float | list = 0.0       # largest accepted |y - predicted position| (0: no check)
    y_stuck: float | list = 0.0      # stuck: y unchanged while q_d moved more than this
    reinit_after: int = 500          # rejections (or failed steps) in a row before re-init
    integrator: str = "rk4"          # "rk4" (the paper's laws) or "discrete" (controller.py)
    saturation_hold: int = 0         # samples the adaptation stays frozen after a clipped torque


def projection(theta, phi, gamma, lower, upper, delta):
    """Eq. (10): the projected adaptation rate for every parameter."""
    rate = gamma * phi
    over = (theta >= upper) & (phi > 0)
    under = (theta <= lower) & (phi < 0)
    rate = np.where(over, gamma * (1.0 + (upper - theta) / delta) * phi, rate)
    rate = np.where(under, gamma * (1.0 + (theta - lower) / delta) * phi, rate)
    return rate


class LeeKhalil(Controller):
    name = "lee-khalil"

    def __init__(self, model, config: LeeKhalilConfig = LeeKhalilConfig(), theta0=None):
        self.cfg = config
        n, p = model.n, model.p
        self.theta0 = model.theta_initial if theta0 is None else np.asarray(theta0, float)
        self.gamma = per_item(config.gamma, p) * parameter_scale(self.theta0,
                                                                 config.scale_by_initial)
        self.kp, self.kv = per_item(config.kp, n), per_item(config.kv, n)
        self.L1, self.L2 = per_item(config.L1, n), per_item(config.L2, n)
        self.g1 = self.L1 / config.epsilon                 # observer gains of Eqs. (11)-(12)
        self.g2 = self.L2 / (config.epsilon * config.epsilon)
        self.sat = per_item(config.saturation, n)
        self.lower, self.upper = model.bounds[:, 0], model.bounds[:, 1]
        check_theta0(self.theta0, self.lower, self.upper, model.physical)
        self.needs_velocity = config.full_state
        self.guarded = not config.full_state
        self.theta_at = 2 * n
        super().__init__(model)

    def initial_state(self, y0=None, ref0=None):
        # x1_hat(0) = y0 - q_d(0) (zero in the paper: the robot starts on the trajectory), x2_hat = 0
        e0 = np.zeros(self.n) if y0 is None or ref0 is None else np.asarray(y0) - ref0.q
        return np.concatenate([e0, np.zeros(self.n), self.theta0])

    def _errors(self, z, meas: Measurement, ref: Reference):
        n = self.n
        if self.cfg.full_state:
            return meas.q - ref.q, meas.qd - ref.qd
        return z[:n], z[n:2 * n]

    def _law(self, z, meas, ref):
        """Eq. (9): returns T^s and the pieces the adaptation law reuses."""
        e, edot = self._errors(z, meas, ref)
        theta = z[2 * self.n:]
        lam = self.cfg.lambda0 / (1.0 + np.linalg.norm(e))
        q_hat = ref.q + e
        qdot_r = ref.qd + edot - lam * e
        Yr = self.model.regressor(q_hat, qdot_r, ref.qd, ref.qdd)
        known = self.model.regressor_offset(q_hat, qdot_r, ref.qd, ref.qdd)  # 0 unless listed
        T = Yr @ theta + known - self.kv * edot - self.kp * e
        return saturate(T, self.sat), Yr, e, edot, lam, q_hat, bool(np.any(np.abs(T) > self.sat))

    def torque(self, z, meas, ref):
        law = self._law(z, meas, ref)
        self.law_saturated = law[-1]             # T^s saturated (the guard's saturation_hold)
        return law[0]

    def _rates(self, z, meas, ref):
        """theta' of Eq. (10) (projected) and the observer's input u = qdd_hat - qdd_d of
        Eq. (12), where qdd_hat is the estimated forward dynamics under T^s of Eq. (9) at the
        observer's own state (not the held torque T: in sampled mode they differ)."""
        n = self.n
        T_s, Yr, e, edot, lam, q_hat, _ = self._law(z, meas, ref)
        theta = z[2 * n:]
        s = edot + lam * e
        phi = -Yr.T @ s
        dtheta = projection(theta, phi, self.gamma, self.lower, self.upper, self.cfg.delta)
        if meas.frozen:
            dtheta = np.zeros(self.p)
        if self.cfg.full_state:
            return dtheta, None
        qdd_hat = self.model.forward_dynamics(q_hat, ref.qd + edot, T_s, theta)
        if not np.all(np.isfinite(qdd_hat)):
            raise FloatingPointError("non-finite estimated acceleration")
        return dtheta, qdd_hat - ref.qdd

    def derivative(self, z, meas, ref, T):
        """Eq. (10) (projected adaptation) and the high-gain observer of Eqs. (11)-(12):
        x1_hat' = x2_hat + g1 (x1 - x1_hat), x2_hat' = g2 (x1 - x1_hat) + u."""
        n = self.n
        dtheta, u = self._rates(z, meas, ref)
        if self.cfg.full_state:
            return np.concatenate([np.zeros(2 * n), dtheta])
        e, edot = z[:n], z[n:2 * n]
        innov = (meas.q - ref.q) - e
        return np.concatenate([edot + self.g1 * innov, self.g2 * innov + u, dtheta])

    def discrete_step(self, z, meas, ref, T, Ts):
        """The observer of Eqs. (11)-(12) advanced exactly with x1 and u held (a rejected
        joint's x1 is its prediction: it keeps following the reference with its error), theta
        by one Euler step of Eq. (10)."""
        n = self.n
        dtheta, u = self._rates(z, meas, ref)
        e, edot = self.observer_step(self.g1, self.g2, Ts, z[:n], z[n:2 * n],
                                     meas.q - ref.q, u, None)
        return np.concatenate([e, edot, z[2 * n:] + Ts * dtheta])

    def discrete_update(self, z):
        """Eq. (10) keeps theta_hat in [a - delta, b + delta] in continuous time; the clip keeps
        the sampled-data step inside it too."""
        z = z.copy()
        d = self.cfg.delta
        z[2 * self.n:] = np.clip(z[2 * self.n:], self.lower - d, self.upper + d)
        return self.keep_physical(z)

    def predict(self, z, ref):
        return ref.q + z[:self.n]                          # q_hat = q_d + e_hat

    def reinit_joint(self, z, i, y, ref):
        z[i] = y - ref.q[i]

    def follow_reference(self, z, i, pos, ref):
        z[i] = pos - ref.q[i]
        z[self.n + i] = 0.0                                # edot_hat = 0: qd_hat = qd_d

    def restart(self, z, ypos, ref, theta):
        return np.concatenate([ypos - ref.q, np.zeros(self.n), theta])

    def estimates(self, z):
        n = self.n
        return {"e_hat": z[:n], "edot_hat": z[n:2 * n], "theta_hat": z[2 * n:]}
