"""Craig-Hsu-Sastry adaptive computed torque with the paper's linear observer (Sec. 4, Eqs. 13-17).

State z = [q_hat (n), qdot_hat (n), theta_hat (p)].

Linear observer per joint, Eq. (17), driven by the measured position y and by v = qdd*:
    q_hat'    = qdot_hat + K1 (y - q_hat)
    qdot_hat' = v        + K2 (y - q_hat)
The acceleration estimate is "a copy of the qdot_hat' term": qdd_hat = v + K2 (y - q_hat).
While a joint's sample is rejected by the gate (pyadapt.controllers.base) its qdot_hat' is the model's
acceleration under the applied torque, M^-1(q_hat, theta_hat) (T - h), instead of v.

Control, Eqs. (13)-(14), with the observer's estimates (the arguments of C^ are unstated in the
paper; by default C^(q_hat, qdot_hat) qdot_hat, with position = "measured" the measured y
replaces q_hat in M^, C^, G^ and Y):
    E    = q_d - q_hat,  E' = qdot_d - qdot_hat                  (servo error, E = q_d - q)
    qdd* = qdd_d + Kv E' + Kp E                                 (14)
    T    = M^(q_hat) qdd* + C^(q_hat, qdot_hat) qdot_hat + G^(q_hat)   (13)

Adaptation, Eq. (15): theta_hat' = Gamma Y(q_hat, qdot_hat, qdd_hat)^T M^-1(q_hat) E1,
E1 = E' + Psi E, with Y(q, qd, qdd) = Y(q, qd, qd, qdd) in the Slotine-Li regressor's notation.
Reset, Eq. (16), after every step: theta_i <- a_i if theta_i <= a_i - delta, and
theta_i <- b_i if theta_i >= b_i + delta.

Full-state variant (baseline): q, qdot and qdd are measured; only theta_hat is integrated.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pyadapt.controllers.base import (Controller, check_theta0, parameter_scale, per_item, renamed_keys,
                         servo_acceleration)


@renamed_keys
@dataclass
class CraigConfig:
    gamma: float | list = 1.0
    kp: float | list = 4.0
    kv: float | list = 4.0          # Kv of Eq. (14)
    psi: float | list = 1.0         # Psi: (s + psi)/(s^2 + kv s + kp) SPR
    K1: float | list = 20.0         # observer gains (Sec. 4.1: poles -10 +- 10 sqrt(2) j)
    K2: float | list = 300.0
    delta: float = 0.1              # reset margin of Eq. (16) (unstated)
    position: str = "observer"      # q in M^, C^, G^, Y: "observer" (q_hat) or "measured" (y)
    full_state: bool = False
    scale_by_initial: bool = False  # Gamma_i = gamma_i * theta0_i^2 (controller.parameter_scale)
    y_min: float | list = 0.0       # plausible measurement range (y_min == y_max: none)
    y_max: float | list = 0.0
    y_jump: float | list = 0.0       # largest accepted |y - predicted position| (0: no check)
    y_stuck: float | list = 0.0      # stuck: y unchanged while q_d moved more than this
    reinit_after: int = 500          # rejections (or failed steps) in a row before re-init
    integrator: str = "rk4"          # "rk4" (the paper's laws) or "discrete" (controller.py)
    saturation_hold: int = 0         # samples the adaptation stays frozen after a clipped torque


def parameter_reset(theta, lower, upper, delta):
    """Eq. (16)."""
    theta = np.where(theta <= lower - delta, lower, theta)
    return np.where(theta >= upper + delta, upper, theta)


class Craig(Controller):
    name = "craig"

    def __init__(self, model, config: CraigConfig = CraigConfig(), theta0=None):
        self.cfg = config
        n, p = model.n, model.p
        self.theta0 = model.theta_initial if theta0 is None else np.asarray(theta0, float)
        self.gamma = per_item(config.gamma, p) * parameter_scale(self.theta0,
                                                                 config.scale_by_initial)
        self.kp, self.kv = per_item(config.kp, n), per_item(config.kv, n)
        self.psi = per_item(config.psi, n)
        self.K1, self.K2 = per_item(config.K1, n), per_item(config.K2, n)
        self.lower, self.upper = model.bounds[:, 0], model.bounds[:, 1]
        if config.position not in ("observer", "measured"):
            raise ValueError(f"craig.position must be 'observer' or 'measured', "
                             f"got {config.position!r}")
        check_theta0(self.theta0, self.lower, self.upper, model.physical)
        self.needs_velocity = self.needs_acceleration = config.full_state
        self.guarded = not config.full_state
        self.theta_at = 2 * n
        super().__init__(model)

    def initial_state(self, y0=None, ref0=None):
        q0 = np.zeros(self.n) if y0 is None else np.asarray(y0, float)
        return np.concatenate([q0, np.zeros(self.n), self.theta0])

    def _state(self, z, meas):
        """(q, qdot) used by the control and adaptation laws."""
        n = self.n
        if self.cfg.full_state:
            return meas.q, meas.qd
        if self.cfg.position == "measured":
            return meas.q, z[n:2 * n]
        return z[:n], z[n:2 * n]

    def _qdd_star(self, q, qd, ref):
        return servo_acceleration(self.kp, self.kv, ref, q, qd)               # Eq. (14)

    def torque(self, z, meas, ref):
        q, qd = self._state(z, meas)
        theta = z[2 * self.n:]
        v = self._qdd_star(q, qd, ref)
        return self.model.computed_torque(q, qd, theta, v)                  # Eq. (13)

    def _input(self, z, meas, ref, T):
        """The observer's input u of Eq. (17): v = qdd* of Eq. (14), or for a rejected joint
        the model's acceleration under the applied torque (instead of assuming v is achieved:
        they differ under saturation)."""
        q, qd = self._state(z, meas)
        u = self._qdd_star(q, qd, ref)
        accept = meas.accept
        if accept is not None and not np.all(accept):
            qdd_model = self.model.forward_dynamics(q, qd, T, z[2 * self.n:])
            if not np.all(np.isfinite(qdd_model)):
                raise FloatingPointError("non-finite predicted acceleration")
            u = np.where(accept, u, qdd_model)
        return u

    def _adaptation(self, z, meas, ref, qdd):
        """theta' of Eq. (15) at the observer's estimates with the acceleration estimate qdd."""
        q, qd = self._state(z, meas)
        theta = z[2 * self.n:]
        E, Edot = ref.q - q, ref.qd - qd
        E1 = Edot + self.psi * E
        Y = self.model.regressor(q, qd, qd, qdd)
        dtheta = self.gamma * (Y.T @ self.model.solve_mass(q, theta, E1))  # Eq. (15)
        return np.zeros(self.p) if meas.frozen else dtheta

    def derivative(self, z, meas, ref, T):
        """The linear observer of Eq. (17), q_hat' = qdot_hat + K1 (y - q_hat),
        qdot_hat' = u + K2 (y - q_hat) (a rejected joint: u alone), and the adaptation law of
        Eq. (15) with qdd = qdot_hat', "a copy of the qdot_hat' term"."""
        n = self.n
        if self.cfg.full_state:
            return np.concatenate([np.zeros(2 * n), self._adaptation(z, meas, ref, meas.qdd)])
        u = self._input(z, meas, ref, T)
        innov = meas.q - z[:n]
        accept = np.ones(n, bool) if meas.accept is None else meas.accept
        qdd = np.where(accept, u + self.K2 * innov, u)
        return np.concatenate([z[n:2 * n] + self.K1 * innov, qdd,
                               self._adaptation(z, meas, ref, qdd)])

    def discrete_step(self, z, meas, ref, T, Ts):
        """Eq. (17) advanced exactly with y and u held (a rejected joint: on its model alone,
        integrate.observer_advance); theta by one step of Eq. (15) at the
        sample's midpoint observer state (z_k + z_k+1) / 2 with the observer's mean acceleration
        over the sample, (qdot_hat_k+1 - qdot_hat_k) / Ts: the law at z_k alone would see the K2
        innovation of a new sample at full size, where the observer absorbs most of it within
        the period (with 12-bit noise on a SCARA the estimates then drifted until M lost
        definiteness)."""
        n = self.n
        u = self._input(z, meas, ref, T)
        q, qd = self.observer_step(self.K1, self.K2, Ts, z[:n], z[n:2 * n], meas.q, u,
                                  meas.accept)
        qdd = (qd - z[n:2 * n]) / Ts
        zm = np.concatenate([0.5 * (z[:n] + q), 0.5 * (z[n:2 * n] + qd), z[2 * n:]])
        return np.concatenate([q, qd, z[2 * n:] + Ts * self._adaptation(zm, meas, ref, qdd)])

    def discrete_update(self, z):
        n = self.n
        z = z.copy()
        z[2 * n:] = parameter_reset(z[2 * n:], self.lower, self.upper, self.cfg.delta)
        return self.keep_physical(z)

    def restart(self, z, ypos, ref, theta):
        return np.concatenate([ypos, ref.qd, theta])

    def estimates(self, z):
        n = self.n
        return {"q_hat": z[:n], "qd_hat": z[n:2 * n], "theta_hat": z[2 * n:]}
