"""Lab twin of the Carleton direct-drive robot (paper Sec. 2.2): what the real robot has and the
controllers' model lacks. Every effect is switchable.

Plant. Each joint is a motor rotor (inertia J_m, where the resolver and the tachometer sit)
coupled to its link by a stiff, lightly damped structural mode (spring k, damper c):
    J_m qdd_m = tau - k (q_m - q_l) - c (qd_m - qd_l) - b qd_m - Fc tanh(qd_m / v_c)
    M_l(q_l) qdd_l + C(q_l, qd_l) qd_l = k (q_m - q_l) + c (qd_m - qd_l)
with M_l = M(q, theta_true) - diag(J_m), so that the rigid equivalent (k -> infinity) is exactly
the bundled model (Eqs. 5-6; C is unchanged since diag(J_m) is constant). The mode frequency
f_i and damping ratio zeta_i set k_i = (2 pi f_i)^2 mu_i and c_i = 2 zeta_i (2 pi f_i) mu_i with
the reduced inertia mu_i = 1 / (1/J_m,i + 1/M_l,ii(q = 0)). With the mode switched off the joint
is rigid (q_m = q_l) with the friction acting on it.

Sensors and actuators (Sec. 2.2): 12-bit resolvers (LSB 2 pi / 4096) on q_m, link 2's with extra
uniform noise of +-1/2 LSB before quantisation ("slightly noisier", Sec. 3.2); a tachometer on
qd_m read by a 12-bit ADC over +-tach_range with Gaussian noise (for full-state baselines and the
PD phase); the torque command goes through a 12-bit DAC over +-5 V at 1.7 Nm/V, i.e. it saturates
at +-8.5 Nm in steps of 10 V / 4096 * 1.7 Nm/V = 4.15 mNm. The controller runs at Ts = 2 ms with
zero-order hold; the plant is integrated by RK4 with `substeps` steps per sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pyadapt.controllers.base import per_item
from pyadapt.integrate import rk4_step
from pyadapt.model import chol_solve, cholesky


@dataclass
class TwinConfig:
    resolver_bits: int = 12
    quantize_position: bool = True
    resolver_noise_lsb: list = field(default_factory=lambda: [0.0, 1.0])  # +-a/2 LSB uniform
                                          # before quantisation (link 2 is noisier, Sec. 3.2)
    tach_bits: int = 12
    tach_range: float = 10.0              # rad/s full scale of the tachometer ADC
    tach_noise: float = 0.02              # rad/s standard deviation
    dac: bool = True                      # 12-bit DAC over +-5 V (else: ideal torque)
    dac_bits: int = 12
    dac_volts: float = 5.0
    torque_constant: float = 1.7          # Nm/V: saturation 8.5 Nm
    mode: bool = True                     # structural mode per link
    mode_hz: list = field(default_factory=lambda: [75.0, 60.0])
    mode_zeta: list = field(default_factory=lambda: [0.02, 0.02])
    motor_inertia: list = field(default_factory=lambda: [0.05, 0.03])   # kg m^2
    friction: bool = True
    viscous: list = field(default_factory=lambda: [0.02, 0.02])         # Nm s/rad
    coulomb: list = field(default_factory=lambda: [0.08, 0.08])         # Nm
    coulomb_velocity: float = 0.01        # rad/s, tanh smoothing of the Coulomb term
    substeps: int = 4
    seed: int = 1


class LabTwin:
    """State s = [q_m, q_l, qd_m, qd_l] (mode on) or [q, qd] (mode off)."""

    def __init__(self, model, cfg: TwinConfig = TwinConfig()):
        self.model, self.cfg = model, cfg
        n = self.n = model.n
        self.Jm = per_item(cfg.motor_inertia, n)
        self.b, self.Fc = per_item(cfg.viscous, n), per_item(cfg.coulomb, n)
        if not cfg.friction:
            self.b, self.Fc = np.zeros(n), np.zeros(n)
        theta = model.theta_true
        M0 = model.mass_matrix(np.zeros(n), theta)
        Ml = np.diag(M0) - self.Jm
        if np.any(Ml <= 0):
            raise ValueError("motor inertia must be below the link's rigid inertia")
        self.mu = 1.0 / (1.0 / self.Jm + 1.0 / Ml)
        w = 2 * np.pi * per_item(cfg.mode_hz, n)
        self.k = w ** 2 * self.mu
        self.c = 2 * per_item(cfg.mode_zeta, n) * w * self.mu
        self.position_lsb = 2 * math.pi / 2 ** cfg.resolver_bits
        self.noise_amp = per_item(cfg.resolver_noise_lsb, n) * self.position_lsb
        self.tach_lsb = 2 * cfg.tach_range / 2 ** cfg.tach_bits
        self.dac_lsb = 2 * cfg.dac_volts / 2 ** cfg.dac_bits
        self.torque_limit = cfg.torque_constant * cfg.dac_volts
        self.rng = np.random.default_rng(cfg.seed)

    # --- state ---------------------------------------------------------------------------
    def initial_state(self, q0):
        z = np.zeros(self.n)
        q0 = np.asarray(q0, float)
        return np.concatenate([q0, q0, z, z]) if self.cfg.mode else np.concatenate([q0, z])

    def motor(self, s):
        """(q_m, qd_m): what the resolver and the tachometer see."""
        n = self.n
        if self.cfg.mode:
            return s[:n], s[2 * n:3 * n]
        return s[:n], s[n:2 * n]

    def link(self, s):
        n = self.n
        if self.cfg.mode:
            return s[n:2 * n], s[3 * n:]
        return s[:n], s[n:2 * n]

    def mode_energy(self, s):
        """Energy in each link's structural mode: 1/2 k d^2 + 1/2 mu d_dot^2, d = q_m - q_l."""
        if not self.cfg.mode:
            return np.zeros(self.n)
        n = self.n
        d, dd = s[:n] - s[n:2 * n], s[2 * n:3 * n] - s[3 * n:]
        return 0.5 * self.k * d ** 2 + 0.5 * self.mu * dd ** 2

    # --- sensors and actuator ------------------------------------------------------------
    def resolver(self, s):
        q = self.motor(s)[0] + self.noise_amp * self.rng.uniform(-0.5, 0.5, self.n)
        if not self.cfg.quantize_position:
            return q
        return self.position_lsb * np.round(q / self.position_lsb)

    def tachometer(self, s):
        v = self.motor(s)[1] + self.cfg.tach_noise * self.rng.standard_normal(self.n)
        v = np.clip(v, -self.cfg.tach_range, self.cfg.tach_range)
        return self.tach_lsb * np.round(v / self.tach_lsb)

    def dac(self, tau_cmd):
        """Commanded torque -> volts -> 12-bit DAC over +-5 V -> applied torque."""
        tau = np.asarray(tau_cmd, float)
        if not self.cfg.dac:
            return np.clip(tau, -self.torque_limit, self.torque_limit)
        volts = np.clip(tau / self.cfg.torque_constant, -self.cfg.dac_volts, self.cfg.dac_volts)
        return self.cfg.torque_constant * self.dac_lsb * np.round(volts / self.dac_lsb)

    # --- dynamics ------------------------------------------------------------------------
    def _friction(self, v):
        return self.b * v + self.Fc * np.tanh(v / self.cfg.coulomb_velocity)

    def derivative(self, s, tau):
        n, model, th = self.n, self.model, self.model.theta_true
        if not self.cfg.mode:
            q, v = s[:n], s[n:]
            M = model.mass_matrix(q, th)
            acc = chol_solve(cholesky(M), tau - model.bias(q, v, th) - self._friction(v))
            return np.concatenate([v, acc])
        qm, ql, vm, vl = s[:n], s[n:2 * n], s[2 * n:3 * n], s[3 * n:]
        spring = self.k * (qm - ql) + self.c * (vm - vl)
        am = (tau - spring - self._friction(vm)) / self.Jm
        Ml = model.mass_matrix(ql, th) - np.diag(self.Jm)
        al = chol_solve(cholesky(Ml), spring - model.bias(ql, vl, th))
        return np.concatenate([vm, vl, am, al])

    def integrate(self, s, tau, Ts):
        """s after Ts under the applied torque tau (after the DAC)."""
        h = Ts / self.cfg.substeps
        for _ in range(self.cfg.substeps):
            s = rk4_step(lambda _t, x: self.derivative(x, tau), 0.0, s, h)
        return s

    # --- the plant interface of the closed loop (pyadapt.sim.plant) -------------------------
    def advance(self, s, T, Ts):
        """One sample under the torque command T: through the DAC, then the dynamics."""
        return self.integrate(s, self.dac(T), Ts)

    def initial_measurement(self, s):
        return self.resolver(s)

    def measure(self, s):
        return self.resolver(s)

    def position(self, s):
        return self.motor(s)[0]      # what the resolvers see: the tracked position

    def velocity(self, s):
        return self.motor(s)[1]

    def record(self, s, T):
        return {"q_l": self.link(s)[0], "tau": self.dac(T), "mode_energy": self.mode_energy(s)}
