"""The plant a closed loop drives: `simulate(..., plant=...)` runs any object with these methods
(s is the plant's state vector, T the torque command held over the sample):

    initial_measurement(s) -> y   the measurement the controller is reset with
    measure(s) -> y               the position measurement of one sample
    advance(s, T, Ts) -> s        the state one sample later (zero-order hold on T)
    position(s), velocity(s)      the tracked joint position (errors, divergence) and its rate
    record(s, T) -> dict          extra per-sample series, kept in SimResult.plant_log

`RigidPlant` is Eq. (1) with the plant's parameters, what `simulate` uses by default; the
Carleton lab twin (`pyadapt.sim.labtwin.LabTwin`: motors, structural modes, resolvers, DAC) is
the other plant, and the lab study runs it through the same loop.
"""
from __future__ import annotations

import numpy as np

from pyadapt.integrate import rk4_step


class RigidPlant:
    """Eq. (1) at `theta`: s = [q, qd], qdd = M^-1 (T - C qd - G) integrated by RK4 with
    `substeps` steps per sample; `sensor` measures q. `theta` may change between samples (a
    payload, `pyadapt.sim.payload`)."""

    def __init__(self, model, theta, sensor, substeps: int = 1):
        self.model, self.theta, self.sensor = model, theta, sensor
        self.n, self.substeps = model.n, int(substeps)

    def initial_state(self, q0):
        return np.concatenate([np.asarray(q0, float), np.zeros(self.n)])

    def initial_measurement(self, s):
        return s[:self.n].copy()     # the observers start at the true position (no noise drawn)

    def measure(self, s):
        return self.sensor.measure(s[:self.n])

    def position(self, s):
        return s[:self.n]

    def velocity(self, s):
        return s[self.n:]

    def acceleration(self, s, T):
        """qdd at s under T (what a full-state baseline that needs it measures)."""
        return self.model.forward_dynamics(s[:self.n], s[self.n:], T, self.theta)

    def advance(self, s, T, Ts):
        n, h = self.n, Ts / self.substeps

        def rhs(_t, x):
            return np.concatenate([x[n:], self.acceleration(x, T)])

        for _ in range(self.substeps):
            s = rk4_step(rhs, 0.0, s, h)
        return s

    def record(self, s, T):
        return {}
