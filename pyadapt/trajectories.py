"""Exact prefiltered reference trajectories.

The paper filters every command signal with the critically damped
second-order prefilter of Eq. (4),

    G(s) = 4 / (s^2 + 4 s + 4) = 4 / (s + 2)^2      (w_n = 2 rad/s, zeta = 1),

i.e. per joint  y'' = 4 (u - y) - 4 y'.  The filter output ``y`` is the
desired position q_d, and its first two derivatives are the desired velocity
and acceleration.  Here these are computed in closed form (no numerical
integration or differentiation).

Every command used here is a sum of *components* ``Re(c * exp(s (t - t0)))``
switched on at a time ``t0``: a step is ``s = 0``, a sinusoid is ``s = j w``.
The zero-state response of G to one unit component is
(``tau = t - t0 >= 0``, ``g = G(s) = 4 / (s + 2)^2``)

    y(tau) = g * [exp(s tau) - (1 + (s + 2) tau) exp(-2 tau)]

which is the steady-state term plus the homogeneous solution
``(A + B tau) exp(-2 tau)`` chosen so that ``y(0) = y'(0) = 0``.  For ``s = 0``
it reduces to the step response ``1 - (1 + 2 tau) exp(-2 tau)``.  The filter
starts at rest at output ``y0`` (default 0): this is the constant ``y0`` plus
the response to a step of ``-y0`` at ``t = 0``.  Before ``t = 0`` the filter is
at rest, so ``evaluate`` returns ``(y0, 0, 0)`` for negative times.

Sec. 2.1 of the paper uses a +/-1 rad square wave of period 20 s
(:class:`SquareWave`); Sec. 2.2 uses the Warshaw trajectory of Eqs. (7)-(8)
(:class:`Warshaw`).
"""

from __future__ import annotations

import abc
import math
import numbers

import numpy as np

__all__ = [
    "Trajectory",
    "SquareWave",
    "Warshaw",
    "prefilter_gain",
    "prefilter_response",
    "make_trajectory",
]

#: Natural frequency of the prefilter of Eq. (4), rad/s.
WN = 2.0

# Upper bound on the number of (time, component) pairs evaluated at once.
_CHUNK_ELEMENTS = 1 << 20


def prefilter_gain(s):
    """Transfer function of Eq. (4), ``G(s) = 4 / (s + 2)^2``, at complex ``s``."""
    s = np.asarray(s, dtype=complex)
    return WN**2 / (s + WN) ** 2


def _component_response(tau, s):
    """Zero-state response of G to a unit input ``exp(s tau)`` switched on at tau = 0.

    ``tau`` is (m, K) real, ``s`` is (K,) complex.  Returns complex arrays
    ``(y, y', y'')`` of shape (m, K), identically zero where ``tau < 0``.
    This is the single place where the filter maths lives.
    """
    on = tau >= 0.0
    tau = np.where(on, tau, 0.0)  # avoid overflow of exp(-2 tau) for tau < 0
    c = s + WN  # = s + 2
    g = WN**2 / c**2
    e = np.exp(s * tau)
    d = np.exp(-WN * tau)
    y = g * (e - (1.0 + c * tau) * d)
    yd = g * (s * e - (s - WN * c * tau) * d)
    ydd = g * (s**2 * e - (WN**2 * c * tau - WN * c - WN * s) * d)
    return y * on, yd * on, ydd * on


def prefilter_response(t, starts, exponents, coeffs, y0=0.0):
    """Exact output of the prefilter Eq. (4) for a sum of switched exponentials.

    The command applied to joint ``i`` is

        u_i(t) = Re( sum_k coeffs[k, i] * exp(exponents[k] * (t - starts[k])) * H(t - starts[k]) )

    (``H`` the unit step) and the filter is at rest at output ``y0`` at
    ``t = 0`` (``starts`` must be >= 0; the ``y0`` offset is added as is, so
    include a step of ``-y0`` at ``t = 0`` among the components for a filter
    at rest at ``y0``).  ``exponents[k]`` must differ from the filter pole -2.

    Parameters
    ----------
    t : (m,) array of times.
    starts : (K,) switch-on times.
    exponents : (K,) complex exponents ``s_k``.
    coeffs : (K, n) complex amplitudes.
    y0 : scalar or (n,) constant output offset.

    Returns
    -------
    (y, y_dot, y_ddot), each an (m, n) float array.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    starts = np.asarray(starts, dtype=float).reshape(-1)
    exponents = np.asarray(exponents, dtype=complex).reshape(-1)
    coeffs = np.asarray(coeffs, dtype=complex)
    if coeffs.ndim != 2 or coeffs.shape[0] != starts.size or exponents.size != starts.size:
        raise ValueError("starts (K,), exponents (K,) and coeffs (K, n) must agree in K")
    if np.any(np.isclose(exponents, -WN)):
        raise ValueError("exponents must differ from the prefilter pole s = -2")
    n = coeffs.shape[1]
    out = np.zeros((3, t.size, n))
    step = max(1, _CHUNK_ELEMENTS // max(1, starts.size))
    for lo in range(0, t.size, step):
        tau = t[lo:lo + step, None] - starts[None, :]
        for j, r in enumerate(_component_response(tau, exponents)):
            out[j, lo:lo + step] = (r @ coeffs).real
    out[0] += np.asarray(y0, dtype=float)
    return out[0], out[1], out[2]


def _as_joint_vector(value, n, name):
    """Broadcast a scalar or length-``n`` sequence to a finite (n,) float array."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have length n={n}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _positive(value, name):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
        math.isfinite(value) and value > 0
    ):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _finite(value, name):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


class Trajectory(abc.ABC):
    """Interface of a desired joint trajectory with ``n`` joints.

    ``evaluate(t)`` returns ``(q_d, q_d_dot, q_d_ddot)``: arrays of shape
    ``(n,)`` for a scalar ``t`` and ``(len(t), n)`` for a 1-D array ``t``.
    """

    n: int

    @abc.abstractmethod
    def evaluate(self, t):
        """Return ``(q_d, q_d_dot, q_d_ddot)`` at time(s) ``t`` (seconds)."""


class _PrefilteredCommand(Trajectory):
    """A command made of switched exponentials, passed through Eq. (4)."""

    def __init__(self, n, y0):
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n = int(n)
        self.y0 = _as_joint_vector(y0, self.n, "y0")

    @abc.abstractmethod
    def _components(self, t_max):
        """Return ``(starts, exponents, coeffs)`` of the command on ``[0, t_max]``."""

    def evaluate(self, t):
        t_arr = np.asarray(t, dtype=float)
        if t_arr.ndim > 1:
            raise ValueError(f"t must be a scalar or a 1-D array, got shape {t_arr.shape}")
        flat = t_arr.reshape(-1)
        if not np.all(np.isfinite(flat)):
            raise ValueError("t must be finite")
        t_max = float(flat.max()) if flat.size else 0.0
        starts, exponents, coeffs = self._components(t_max)
        # Filter at rest at y0: constant y0 plus the response to a -y0 step at t = 0.
        starts = np.concatenate(([0.0], starts))
        exponents = np.concatenate(([0.0], exponents))
        coeffs = np.vstack((-self.y0[None, :], coeffs))
        y, yd, ydd = prefilter_response(flat, starts, exponents, coeffs, self.y0)
        if t_arr.ndim == 0:
            return y[0], yd[0], ydd[0]
        return y, yd, ydd


class SquareWave(_PrefilteredCommand):
    """Prefiltered square-wave command (Sec. 2.1, filter Eq. (4)).

    Command for joint ``i``::

        u_i(t) = amplitude * joints[i] * sq(t - phase),
        sq(x)  = +1 if (x mod period) < period / 2 else -1,

    i.e. ``+amplitude`` for the first half period and ``-amplitude`` for the
    second half, repeating; the wave is *delayed* by ``phase`` seconds, so its
    rising edges are at ``t = phase + k * period`` and its falling edges at
    ``t = phase + period / 2 + k * period``.  The command is right-continuous
    (at an edge it already has the new value).  The command is applied from
    ``t = 0`` with the filter at rest at output ``y0`` (default 0), so with
    the defaults ``q_d(0) = 0``, ``q_d_dot(0) = 0`` and ``q_d_ddot(0) = 4``.

    The response is the exact superposition of step responses
    ``1 - (1 + 2 tau) exp(-2 tau)`` of every switch up to ``t``.

    Parameters
    ----------
    n : number of joints.
    amplitude : command peak value (rad); the paper uses 1.0.
    period : period in seconds; the paper uses 20.0.
    phase : delay of the wave in seconds (see above).
    joints : optional length-``n`` per-joint multipliers (sign / scale) of the
        command; default all ones (every joint gets the same command).
    y0 : initial (rest) output of the filter, scalar or length ``n``.
    """

    def __init__(self, n, amplitude=1.0, period=20.0, phase=0.0, joints=None, y0=0.0):
        super().__init__(n, y0)
        self.amplitude = _finite(amplitude, "amplitude")
        self.period = _positive(period, "period")
        self.phase = _finite(phase, "phase")
        self.joints = _as_joint_vector(1.0 if joints is None else joints, self.n, "joints")

    def command(self, t):
        """The unfiltered command ``u(t)``: (n,) for scalar ``t``, (len(t), n) for arrays."""
        t = np.asarray(t, dtype=float)
        x = np.mod(t - self.phase, self.period)
        sign = np.where(x < 0.5 * self.period, 1.0, -1.0)
        return self.amplitude * sign[..., None] * self.joints

    def _components(self, t_max):
        half = 0.5 * self.period
        # Edge m (any integer) is at phase + m * half: rising for even m,
        # falling for odd m; the command is +A after an even edge.
        # The first edge at or after t = 0 is at base in [0, half).
        m0 = math.ceil(-self.phase / half)
        base = self.phase + m0 * half
        if base >= half:  # rounding guard
            m0, base = m0 - 1, base - half
        if base <= 0.0:  # an edge exactly at t = 0 is the initial value itself
            m0, base = m0 + 1, base + half
        # One spare edge beyond t_max (masked out) guards against rounding.
        k_count = math.floor((t_max - base) / half) + 2 if t_max >= base else 0
        m = m0 + np.arange(k_count)
        edges = self.phase + m * half
        jumps = np.where(m % 2 == 0, 2.0, -2.0) * self.amplitude
        u0 = (1.0 if (m0 - 1) % 2 == 0 else -1.0) * self.amplitude  # value on (0, first edge)
        starts = np.concatenate(([0.0], edges))
        coeffs = np.vstack((u0 * self.joints[None, :], jumps[:, None] * self.joints[None, :]))
        return starts, np.zeros(starts.size), coeffs


class Warshaw(_PrefilteredCommand):
    """Prefiltered Warshaw trajectory of the experiments (Sec. 2.2), n = 2.

    Command, Eqs. (7)-(8)::

        u_1(t) = cos(2 w t) - cos(4 w t)
        u_2(t) = (pi / 2) - 1.9 + sin(w t) + sin(2 w t)

    with ``w = omega`` (the paper uses 1.257 rad/s), applied from ``t = 0``
    to the prefilter Eq. (4) at rest at output ``y0`` (default 0 for both
    joints: the paper's PD phase first brings the links close to 0 rad).
    The output is therefore the steady-state response (each sinusoid scaled
    by ``G(j k w)``, the constant passed with unit gain) plus a decaying
    transient ``(A + B t) exp(-2 t)`` fixed by ``y(0) = y0``, ``y'(0) = 0``.
    """

    #: Constant offset of Eq. (8).
    OFFSET = math.pi / 2.0 - 1.9

    def __init__(self, omega=1.257, y0=0.0):
        super().__init__(2, y0)
        self.omega = _positive(omega, "omega")

    def command(self, t):
        """The unfiltered command of Eqs. (7)-(8): (2,) or (len(t), 2)."""
        t = np.asarray(t, dtype=float)
        w = self.omega
        u1 = np.cos(2 * w * t) - np.cos(4 * w * t)
        u2 = self.OFFSET + np.sin(w * t) + np.sin(2 * w * t)
        return np.stack((u1, u2), axis=-1)

    def _components(self, t_max):
        w = self.omega
        # cos(x) = Re(e^{jx}), sin(x) = Re(-j e^{jx}); constant = step (s = 0).
        exponents = np.array([0.0, 1j * w, 2j * w, 4j * w])
        coeffs = np.array(
            [
                [0.0, self.OFFSET],
                [0.0, -1j],
                [1.0, -1j],
                [-1.0, 0.0],
            ]
        )
        return np.zeros(exponents.size), exponents, coeffs


class Sines(_PrefilteredCommand):
    """Prefiltered sinusoids about a rest pose, one per joint (serial-robot experiments).

    Command for joint ``i``::

        u_i(t) = y0_i + amplitude_i * sin(omega_i * t)

    applied from ``t = 0`` to the prefilter Eq. (4) at rest at ``y0``, so ``q_d(0) = y0``,
    ``q_d_dot(0) = 0`` and the reference is smooth (C^1 with a continuous second derivative:
    the command itself is continuous). Default frequencies are distinct per joint
    (``0.5 + 0.15 i`` rad/s) so that the joints are excited independently.
    """

    def __init__(self, n, amplitude=0.3, omega=None, y0=0.0):
        super().__init__(n, y0)
        self.amplitude = _as_joint_vector(amplitude, self.n, "amplitude")
        default = [0.5 + 0.15 * i for i in range(self.n)]
        self.omega = _as_joint_vector(default if omega is None else omega, self.n, "omega")
        if np.any(self.omega <= 0):
            raise ValueError("omega must be positive for every joint")

    def command(self, t):
        t = np.asarray(t, dtype=float)
        return self.y0 + self.amplitude * np.sin(self.omega * t[..., None])

    def _components(self, t_max):
        # y0 as a step at t = 0, sin(w t) = Re(-j e^{j w t}) per joint
        exponents = np.concatenate(([0.0], 1j * self.omega))
        coeffs = np.zeros((self.n + 1, self.n), dtype=complex)
        coeffs[0] = self.y0
        coeffs[1 + np.arange(self.n), np.arange(self.n)] = -1j * self.amplitude
        return np.zeros(exponents.size), exponents, coeffs


_KINDS = {
    "square": (SquareWave, {"amplitude", "period", "phase", "joints", "y0"}),
    "warshaw": (Warshaw, {"omega", "y0"}),
    "sines": (Sines, {"amplitude", "omega", "y0"}),
}


def make_trajectory(cfg: dict, n: int) -> Trajectory:
    """Build a trajectory from a config dict.

    ``{"kind": "square", "amplitude": 1.0, "period": 20.0, "phase": 0.0,
    "joints": [...], "y0": 0.0}`` gives a :class:`SquareWave` with ``n``
    joints; ``{"kind": "warshaw", "omega": 1.257, "y0": 0.0}`` gives a
    :class:`Warshaw` trajectory (requires ``n == 2``).  Keys other than
    ``kind`` are optional.  An unknown kind, an unknown key or an invalid
    value raises ``ValueError`` naming the key.
    """
    if not isinstance(cfg, dict):
        raise ValueError(f"trajectory config must be a dict, got {type(cfg).__name__}")
    if "kind" not in cfg:
        raise ValueError("trajectory config is missing the key 'kind'")
    kind = cfg["kind"]
    if kind not in _KINDS:
        raise ValueError(f"unknown trajectory 'kind' {kind!r}; expected one of {sorted(_KINDS)}")
    cls, allowed = _KINDS[kind]
    params = {key: value for key, value in cfg.items() if key != "kind"}
    for key in params:
        if key not in allowed:
            raise ValueError(
                f"unknown key {key!r} for trajectory kind {kind!r}; allowed: {sorted(allowed)}"
            )
    if cls is Warshaw:
        if n != 2:
            raise ValueError(f"trajectory kind 'warshaw' needs n = 2 joints, got n={n!r}")
        return Warshaw(**params)
    return cls(n, **params)
