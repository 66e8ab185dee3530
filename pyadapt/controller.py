"""Shared pieces of the reference controllers: reference sample, measurement, base class.

Every controller has a state vector z (observer states, parameter estimates, covariance) and
defines its continuous-time dynamics:

* ``torque(z, meas, ref)``        the control law T(z, y, reference);
* ``derivative(z, meas, ref, T)`` dz/dt given the applied torque T;
* ``discrete_update(z)``          instantaneous actions after each step (Craig's reset, Eq. 16;
                                  symmetrising the EKF covariance).

Sampled-data semantics (``step``, the scheme the C core implements): at t_k the position y_k is
sampled and T_k = torque(z_k, y_k, r_k) is computed and held for one sample period Ts; the
controller state is advanced by ONE classical RK4 step of size Ts of dz/dt = derivative(z, y_k,
r_k, T_k) with y_k, the reference r_k and T_k held constant over the step; then
z_{k+1} = discrete_update(z). (Forward Euler would put the Lee-Khalil observer at eps = Ts on its
stability boundary; RK4's region contains those eigenvalues, see tests/test_controllers.py.)

In *continuous* mode the simulator integrates derivative() together with the plant inside the
same RK4, with the torque recomputed at every stage.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .integrate import rk4_step


@dataclass
class Reference:
    """Desired position, velocity and acceleration at one instant."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


@dataclass
class Measurement:
    """Measured joint positions; full-state baselines also get the true velocity and
    acceleration (qd, qdd), which output-feedback controllers never read."""

    q: np.ndarray
    qd: np.ndarray | None = None
    qdd: np.ndarray | None = None


def per_item(value, k):
    """A scalar or a length-k sequence (a gain per joint or parameter) as a float array."""
    return np.broadcast_to(np.asarray(value, float), (k,)).copy()


def parameter_scale(theta0, enabled: bool):
    """Per-parameter scale s_i = max(|theta0_i|, 1e-2 max_j |theta0_j|)^2 (ones when disabled).

    With base parameters of serial robots spanning several decades, one adaptation gain (or
    one parameter-noise intensity) for all would make the small ones (wrist inertias) race
    and the large ones crawl: theta_i' = gamma_i Y_i^T s with Y_i ~ torque / theta_i moves every
    parameter at the same *relative* rate when gamma_i ~ theta_i^2. The controller only knows
    its initial estimates, so the scale is taken from theta0."""
    theta0 = np.asarray(theta0, float)
    if not enabled:
        return np.ones_like(theta0)
    floor = 1e-2 * max(float(np.abs(theta0).max()), 1e-12)
    return np.maximum(np.abs(theta0), floor) ** 2


def saturate(T, limit):
    """Component-wise saturation to +-limit (limit None: no saturation)."""
    if limit is None:
        return T
    return np.clip(T, -limit, limit)


class Controller:
    """Base class; subclasses define the state layout and the three methods above."""

    name = "controller"
    needs_velocity = False       # full-state baselines read meas.qd
    needs_acceleration = False   # and meas.qdd (given after the torque is known)

    def __init__(self, model):
        self.model = model
        self.n, self.p = model.n, model.p
        self.z = self.initial_state()

    def initial_state(self, y0=None, ref0: Reference | None = None) -> np.ndarray:
        """State at the first sample; observers start at the first measurement y0 (at rest;
        y0 = None means zero)."""
        raise NotImplementedError

    def torque(self, z, meas: Measurement, ref: Reference) -> np.ndarray:
        raise NotImplementedError

    def derivative(self, z, meas: Measurement, ref: Reference, T) -> np.ndarray:
        raise NotImplementedError

    def discrete_update(self, z) -> np.ndarray:
        return z

    def reset(self, y0=None, ref0: Reference | None = None):
        self.z = self.initial_state(y0, ref0)

    def advance(self, meas: Measurement, ref: Reference, T, Ts: float):
        """Sampled mode: advance the state over one sample with y, r and T held (see module)."""
        if self.needs_acceleration and meas.qdd is None:
            raise ValueError(f"{self.name}: full-state baseline needs the measured acceleration")
        z = rk4_step(lambda _t, zz: self.derivative(zz, meas, ref, T), 0.0, self.z, Ts)
        self.z = self.discrete_update(z)

    def step(self, meas: Measurement, ref: Reference, Ts: float) -> np.ndarray:
        """Sampled mode: the torque for this sample, then advance the state over Ts."""
        T = self.torque(self.z, meas, ref)
        self.advance(meas, ref, T, Ts)
        return T

    # --- logging ------------------------------------------------------------------------
    def estimates(self, z) -> dict:
        """Named views of the state for logging: q_hat, qd_hat, theta_hat (and P)."""
        raise NotImplementedError
