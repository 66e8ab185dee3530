"""Context baseline: computed torque with the true parameters and the true state.

T = M(q) (qdd_d + Kv (qdot_d - qdot) + Kp (q_d - q)) + C(q, qdot) qdot + G(q), theta = true.
(The other baselines, the adaptive laws fed the true velocity, are the `full_state` options of
LeeKhalil and Craig.)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pyadapt.controllers.base import Controller, per_item, renamed_keys, servo_acceleration


@renamed_keys
@dataclass
class ComputedTorqueConfig:
    kp: float | list = 4.0
    kv: float | list = 4.0


class ComputedTorque(Controller):
    name = "computed-torque"
    needs_velocity = True

    def __init__(self, model, config: ComputedTorqueConfig = ComputedTorqueConfig()):
        self.cfg = config
        self.kp, self.kv = per_item(config.kp, model.n), per_item(config.kv, model.n)
        super().__init__(model)

    def initial_state(self, y0=None, ref0=None):
        return np.zeros(0)

    def torque(self, z, meas, ref):
        th = self.model.theta_true
        v = servo_acceleration(self.kp, self.kv, ref, meas.q, meas.qd)        # Eq. (14)
        return self.model.computed_torque(meas.q, meas.qd, th, v)            # Eq. (13)

    def derivative(self, z, meas, ref, T):
        return np.zeros(0)

    def estimates(self, z):
        return {}
