"""Shared pieces of the reference controllers: reference sample, measurement, base class.

Every controller has a state vector z (observer states, parameter estimates, covariance) and
defines its continuous-time dynamics:

* ``torque(z, meas, ref)``        the control law T(z, y, reference);
* ``derivative(z, meas, ref, T)`` dz/dt given the applied torque T;
* ``discrete_update(z)``          instantaneous actions after each step (Craig's reset, Eq. 16;
                                  symmetrising the EKF covariance).

Sampled-data semantics (``step``, the scheme the C core implements, csrc/pa_step.h): at t_k the
position y_k is sampled and gated, T_k = saturate(torque(z_k, y_k, r_k)) is computed and held
for one sample period Ts; the controller state is advanced by ONE classical RK4 step of size Ts
of dz/dt = derivative(z, y_k, r_k, T_k) with y_k, the reference r_k and T_k held constant over
the step; then z_{k+1} = discrete_update(z). (Forward Euler would put the Lee-Khalil observer at
eps = Ts on its stability boundary; RK4's region contains those eigenvalues, see
tests/controllers/test_controllers.py.)

With ``integrator = "discrete"`` the RK4 step is replaced by the controller's ``discrete_step``:
one evaluation of the model per sample. Lee-Khalil and Craig advance their linear observers by
the exact zero-order-hold discretisation (`pyadapt.integrate.observer_zoh`: the stiff high-gain
part is exact for any eps / Ts) with the model acceleration held, and theta by one Euler step;
the EKF makes one measurement update and one prediction (`pyadapt.controllers.ekf`).

Fault rules of the output-feedback controllers (``guarded_step``; status codes in
`pyadapt.status`), identical to the C core:

1. A non-finite reference: PA_ERR_INPUT, the gravity hold torque G(y_last, theta_good)
   (saturated; zero if not finite), the state untouched.
2. Measurement gate per joint: finite, inside [y_min, y_max] (when y_min < y_max), within y_jump
   of the predicted position (when y_jump > 0), not stuck (when y_stuck > 0: unchanged to the
   bit while the reference moved by more than y_stuck since the reading was last explained, by
   a change or by the reference coming towards it from further than y_stuck, for at most
   reinit_after unchanged samples; found stuck after accepted samples, the joint is re-anchored
   where the reference took it: ``follow_reference``; when that reading moves again, finite,
   in range and within y_jump of the previous sample, the joint restarts from it even beyond
   y_jump of the prediction, a recovery; likewise a joint back from a dropout, a
   non-finite sample since its last accepted one, restarts from its second plausible
   sample in a row within y_jump of the first when that lies beyond y_jump of the
   prediction); the EKF adds a chi-square innovation gate. A
   rejected joint's y is replaced by the prediction and the adaptation is frozen for the sample
   (PA_WARN_OUTLIER). After more than ``reinit_after`` rejections in a row of a finite, in-range
   sample, that joint's position estimate is re-initialised from it (a recovery). Lee-Khalil
   and Craig re-sync a joint (position estimate := y) at its first accepted sample after
   rejections, so their observers never absorb a blind run's drift in one sample.
3. T_k from the gated measurement; the gravity hold if it is not finite. If the actuator limit
   clips it, the adaptation of the laws that assume their torque is applied (``law_torque``:
   Lee-Khalil, Craig) is frozen for the sample. With ``saturation_hold`` > 0 (their configs; 0,
   the paper's laws, by default) Lee-Khalil's T^s saturation counts as clipped too, and the
   adaptation stays frozen for the saturation_hold samples after a clipped sample (the error
   the clipping left decays over the loop's settling time; adapting on it learns the clipping).
4. If the RK4 step fails (estimated M not positive definite, a non-finite value, or the new
   position estimate of an accepted joint more than 2 y_jump from its measurement: the step blew
   up) it is retried with the adaptation frozen; if that fails too the state is re-initialised: positions from the
   accepted samples, a rejected joint's from its prediction (else, not finite or out of range,
   the last accepted), velocities from the reference, theta = the last
   good parameters (theta at the start of the last normal step; theta0 after more than
   ``reinit_after`` failures in a row), the EKF's P = P0 (PA_ERR_STATE, a recovery).

In *continuous* mode the simulator integrates derivative() together with the plant inside the
same RK4, with the torque recomputed at every stage (no gate: the paper's idealised setting).
"""
from __future__ import annotations

import functools
import re
from dataclasses import dataclass

import numpy as np

from modelgen.physical import body_ok, project

from pyadapt.integrate import observer_advance, observer_zoh, rk4_step
from pyadapt.status import HEADER, PA_ERR_INPUT, PA_ERR_STATE, PA_OK, PA_WARN_OUTLIER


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
    accept: np.ndarray | None = None   # per joint: the sample passed the gate (None: all)
    frozen: bool = False               # adaptation frozen for this sample (theta' = 0)


# config keys that were renamed: old name -> new name (issue 14: the velocity gain is kv in C,
# so it is kv in the Python configs and experiment files too)
RENAMED = {"kd": "kv"}


def renamed_keys(cls):
    """Class decorator of a config dataclass: a renamed keyword (RENAMED) raises a TypeError
    naming the new key instead of the generic 'unexpected keyword argument'."""
    init = cls.__init__

    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        for old, new in RENAMED.items():
            if old in kwargs:
                raise TypeError(f"{cls.__name__}.{old}: renamed to {new}")
        init(self, *args, **kwargs)

    cls.__init__ = __init__
    return cls


# the configs' `integrator` values, read from csrc/pa_integrator.h (one source): the position
# in the tuple is the C code (PA_INTEGRATOR_RK4 = 0 -> "rk4", PA_INTEGRATOR_DISCRETE = 1)
_CODES = dict((int(code), name.lower()) for name, code in re.findall(
    r"^#define PA_INTEGRATOR_([A-Z0-9]+) (\d+)\b", (HEADER.parent / "pa_integrator.h").read_text(),
    re.M))
INTEGRATORS = tuple(_CODES[k] for k in range(len(_CODES)))


def check_integrator(value) -> int:
    """The C code of a config's integrator; ValueError naming the choices otherwise."""
    if value not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {', '.join(map(repr, INTEGRATORS))}, "
                         f"got {value!r}")
    return INTEGRATORS.index(value)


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


def check_count(name, value, minimum):
    """An integer config field (a number of samples) >= minimum, as the C init checks it."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def gate_fields(cfg, n):
    """(y_min, y_max, y_jump, y_stuck, reinit_after) of a controller config, checked like the
    C init."""
    keys = ("y_min", "y_max", "y_jump", "y_stuck")
    y_min, y_max, y_jump, y_stuck = (per_item(getattr(cfg, k), n) for k in keys)
    for key, v in zip(keys, (y_min, y_max, y_jump, y_stuck)):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{key} must be finite, got {list(v)}")
    if np.any(y_min > y_max):
        raise ValueError(f"y_min must not exceed y_max, got {list(y_min)} > {list(y_max)}")
    return y_min, y_max, y_jump, y_stuck, check_count("reinit_after", cfg.reinit_after, 1)


def check_theta0(theta0, lower, upper, physical=None):
    """The initial estimate must be finite and inside its bounds, and for the physical set
    physically consistent (as the C *_init checks)."""
    theta0 = np.asarray(theta0, float)
    bad = ~np.isfinite(theta0) | (theta0 < lower) | (theta0 > upper)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(f"theta0[{i}] = {theta0[i]} lies outside its bounds "
                         f"[{lower[i]}, {upper[i]}]")
    if physical is not None:
        for b, at in enumerate(physical.at):
            if not body_ok(theta0[at:at + 10], physical.eps[b], physical.mass_min[b]):
                raise ValueError(f"theta0[{at}:{at + 10}] (body {b}) is not physically "
                                 f"consistent: its pseudo-inertia must be positive definite "
                                 f"with margin {physical.eps[b] / 2:g} and its mass at least "
                                 f"{physical.mass_min[b]:g}")
        neg = [k for k in physical.nonneg if not theta0[k] >= 0]
        if neg:
            raise ValueError(f"theta0[{neg[0]}] = {theta0[neg[0]]}: rotor inertia and friction "
                             "estimates must be >= 0")


def servo_acceleration(kp, kv, ref: Reference, q, qd):
    """Eq. (14): qdd* = qdd_d + Kv (qd_d - qd) + Kp (q_d - q) (Craig, the EKF, computed torque)."""
    return ref.qdd + kv * (ref.qd - qd) + kp * (ref.q - q)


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

    guarded = False              # the output-feedback controllers: the fault rules above
    resync = True                # re-sync a joint at its first accepted sample after rejections
    law_torque = True            # the adaptation assumes the law's torque is applied: frozen
                                 # on a sample whose torque saturates
    theta_at = 0                 # offset of theta in z (guarded controllers)
    law_saturated = False        # set by torque(): the law saturated its own output (T^s)

    def __init__(self, model):
        self.model = model
        self.n, self.p = model.n, model.p
        self.torque_limit = model.torque_limit
        self.z = self.initial_state()
        self.last_status = PA_OK
        self.steps = self.errors = self.outliers = self.recoveries = 0
        self.integrator = check_integrator(getattr(getattr(self, "cfg", None), "integrator",
                                                   "rk4"))
        if self.integrator and not self.guarded:
            raise ValueError("integrator = 'discrete' is for the output-feedback controllers "
                             "(the full_state baselines step with RK4)")
        self._zoh = None
        if self.guarded:
            (self.y_min, self.y_max, self.y_jump, self.y_stuck,
             self.reinit_after) = gate_fields(self.cfg, self.n)
            self.saturation_hold = check_count(
                "saturation_hold", getattr(self.cfg, "saturation_hold", 0), 0)
            self._guard_reset(None)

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

    def discrete_step(self, z, meas: Measurement, ref: Reference, T, Ts) -> np.ndarray:
        """integrator = "discrete": the state after one sample (before discrete_update)."""
        raise NotImplementedError

    def observer_step(self, g1, g2, Ts, a, b, m, u, accept):
        """The linear observer a' = b + g1 (m - a), b' = g2 (m - a) + u over one sample with m
        and u held, exactly (integrate.observer_zoh, computed once per Ts as the C init does);
        with `accept`, a rejected joint on its model alone (integrate.observer_advance)."""
        if self._zoh is None or self._zoh[0] != Ts:
            self._zoh = (Ts, *observer_zoh(g1, g2, Ts))
        return observer_advance(self._zoh[1], self._zoh[2], a, b, m, u, accept, Ts)

    def _stage(self, zz):
        """An RK4 stage's state: for the physical set, theta projected (a copy), so that every
        stage's model is a physical robot (as rk4 in csrc/pa_step.h)."""
        return zz if self.model.physical is None else self.keep_physical(np.array(zz, float))

    def keep_physical(self, z) -> np.ndarray:
        """parameters = "physical": theta in z projected onto the consistent set, in place
        (modelgen.physical; after the box clip or reset, as csrc/pa_physical.h)."""
        lay = self.model.physical
        if lay is not None:
            th = slice(self.theta_at, self.theta_at + self.p)
            z[th] = project(z[th], lay)
        return z

    def reset(self, y0=None, ref0: Reference | None = None) -> int:
        """Back to the initial state at the first measurement y0; a non-finite y0 leaves the
        previous state intact and returns PA_ERR_INPUT (as the C *_reset)."""
        z = self.initial_state(y0, ref0)
        if not np.all(np.isfinite(z)) or (y0 is not None and not np.all(np.isfinite(y0))):
            return PA_ERR_INPUT
        self.z = z
        if self.guarded:
            self._guard_reset(y0)
        return PA_OK

    # --- fault rules (guarded controllers) ------------------------------------------------
    def _guard_reset(self, y0):
        self.y_last = np.zeros(self.n) if y0 is None else np.array(y0, float)
        self.theta_good = np.array(self.theta0, float)
        self.reject_run = np.zeros(self.n, dtype=int)
        self.stuck = np.zeros(self.n, dtype=bool)   # froze while trusted, not live since
        self.lost = np.zeros(self.n, dtype=bool)    # a non-finite sample since the last accepted
        self.same_run = np.zeros(self.n, dtype=int)  # consecutive samples with y_i unchanged
        self.y_raw = np.full(self.n, np.nan)       # the first sample counts as a change
        self.ref_at_change = np.zeros(self.n)
        self.fail_run = 0
        self.hold_run = 0             # samples the adaptation stays frozen after a clip

    def _in_range(self, v):
        """Per joint: v inside [y_min, y_max] (always, where y_min == y_max: no range)."""
        return ~(self.y_min < self.y_max) | ((v >= self.y_min) & (v <= self.y_max))

    def predict(self, z, ref) -> np.ndarray:
        """The position estimate at this sample (what the gate compares y with)."""
        return np.array(z[:self.n])

    def reinit_joint(self, z, i, y, ref):
        """Joint i's position estimate set to y, in place (velocity kept)."""
        z[i] = y

    def follow_reference(self, z, i, pos, ref):
        """Joint i's position estimate := pos and its velocity := the reference's, in place
        (a reading found stuck: the joint is taken to have followed the reference)."""
        z[i] = pos
        z[self.n + i] = ref.qd[i]

    def restart(self, z, ypos, ref, theta) -> np.ndarray:
        """The state re-initialised: positions ypos, velocities of the reference, theta."""
        raise NotImplementedError

    def gate(self, z, y, yhat, accept, Ts) -> bool:
        """Optional gate over the accepted rows (the EKF's chi-square test); True: accept."""
        return True

    def after_step(self, status) -> int:
        """Per-controller check after a step (the EKF's covariance); returns the status."""
        return status

    def hold_torque(self):
        """Gravity hold G(y_last, theta_good), saturated; zero if not finite."""
        T = saturate(self.model.gravity(self.y_last, self.theta_good), self.torque_limit)
        return T if np.all(np.isfinite(T)) else np.zeros(self.n)

    def _try_advance(self, z, meas, ref, T, Ts, y):
        """The state over one sample (one RK4 step, or discrete_step), or None where a stage
        fails or the result no longer explains the accepted measurements y within 2 y_jump (as
        the C advance and consistent)."""
        try:
            if self.integrator:
                out = self.discrete_step(z, meas, ref, T, Ts)
            else:
                out = rk4_step(lambda _t, zz: self.derivative(self._stage(zz), meas, ref, T),
                               0.0, z, Ts)
        except (np.linalg.LinAlgError, FloatingPointError):
            return None
        if not np.all(np.isfinite(out)):
            return None
        far = ~(np.abs(y - self.predict(out, ref)) <= 2 * self.y_jump)
        return None if np.any(meas.accept & (self.y_jump > 0) & far) else out

    def guarded_step(self, meas: Measurement, ref: Reference, Ts: float) -> np.ndarray:
        """One sample under the fault rules of the module docstring; sets last_status."""
        with np.errstate(all="ignore"):
            T, status = self._guarded(np.asarray(meas.q, float), ref, Ts)
        self.last_status = self.after_step(status)
        return T

    def _guarded(self, y, ref, Ts):
        n = self.n
        self.steps += 1
        if not (np.all(np.isfinite(ref.q)) and np.all(np.isfinite(ref.qd))
                and np.all(np.isfinite(ref.qdd))):
            self.errors += 1
            return self.hold_torque(), PA_ERR_INPUT
        z = self.z.copy()
        yhat = self.predict(z, ref)
        finite = np.isfinite(y)
        in_range = self._in_range(y)
        same = finite & (y == self.y_raw)              # unchanged to the bit (NaN: a change)
        # a reference still coming towards the reading from further than y_stuck explains it
        # (a joint waiting for the reference after a large error; for at most reinit_after
        # samples); otherwise the reading is stuck once the reference has moved y_stuck since
        # the reading was last explained
        self.same_run = np.where(same, self.same_run + 1, 0)
        dist = np.abs(ref.q - y)
        waiting = same & (dist < np.abs(self.ref_at_change - y)) & (dist > self.y_stuck) & (
            self.same_run <= self.reinit_after)
        stuck = same & ~waiting & (self.y_stuck > 0) & (
            np.abs(ref.q - self.ref_at_change) > self.y_stuck)
        self.ref_at_change = np.where(same & ~waiting, self.ref_at_change, ref.q)
        previous, self.y_raw = self.y_raw, y.copy()
        # a reading found stuck while it was being accepted: since it froze the observer has
        # fitted a stopped joint, so the joint is re-anchored where the reference took it
        froze = stuck & (self.reject_run == 0)
        for i in np.nonzero(froze)[0]:
            yhat[i] = y[i] + (ref.q[i] - self.ref_at_change[i])
            self.follow_reference(z, i, yhat[i], ref)
        self.stuck |= froze
        # a reading live again restarts the joint from it, even beyond the jump gate (the arm
        # may have drifted that far while the joint was blind), once it is consistent: finite,
        # in range, within y_jump of the previous sample (one garbage word is not enough). Live
        # again: a stuck reading that moves, or a joint back from a dropout (a non-finite
        # sample since its last accepted one: nothing known of it meanwhile; an offset reading
        # wandering in and out of range is no dropout) beyond the jump gate, after a plausible
        # sample
        consistent = finite & in_range & ~((self.y_jump > 0)
                                           & ~(np.abs(y - previous) <= self.y_jump))
        moved = ~same & self.stuck
        back = (self.lost & (self.y_jump > 0) & self._in_range(previous)
                & ~(np.abs(y - yhat) <= self.y_jump))
        for i in np.nonzero(consistent & (moved | back))[0]:
            self.reinit_joint(z, i, y[i], ref)
            yhat[i] = y[i]
            if moved[i]:
                self.stuck[i] = False
            self.recoveries += 1
        self.lost |= ~finite
        accept = finite & in_range & ~stuck & ~((self.y_jump > 0)
                                                & ~(np.abs(y - yhat) <= self.y_jump))
        if not self.gate(z, y, yhat, accept, Ts):
            accept[:] = False
        rejected = False
        yuse = np.empty(n)
        for i in range(n):
            if not accept[i]:
                self.reject_run[i] += 1
                if self.reject_run[i] > self.reinit_after and finite[i] and in_range[i]:
                    self.reinit_joint(z, i, y[i], ref)
                    yhat[i] = y[i]
                    accept[i] = True
                    self.recoveries += 1
                else:
                    rejected = True
            elif self.reject_run[i] > 0 and self.resync:
                self.reinit_joint(z, i, y[i], ref)     # back after rejections: re-sync
                yhat[i] = y[i]
            if accept[i]:
                self.reject_run[i] = 0
                if not same[i]:
                    self.stuck[i] = False      # a frozen reading taken stays suspect
                self.lost[i] = False
                self.y_last[i] = y[i]
                yuse[i] = y[i]
            else:
                yuse[i] = yhat[i]
        if rejected:
            self.outliers += 1
        meas = Measurement(yuse, accept=accept, frozen=rejected)
        self.law_saturated = False
        T_law = self.torque(z, meas, ref)
        T = saturate(T_law, self.torque_limit)
        # the law's torque not applied (or, when held, Lee-Khalil's T^s saturated)
        if (self.law_torque and self.torque_limit is not None
                and np.any(np.abs(T_law) > self.torque_limit)) or (
                self.saturation_hold > 0 and self.law_saturated):
            meas.frozen = True
            self.hold_run = self.saturation_hold
        elif self.hold_run > 0:
            meas.frozen = True            # settling after a clip
            self.hold_run -= 1
        ok = bool(np.all(np.isfinite(T)))
        if not ok:
            T = self.hold_torque()
        theta_start = z[self.theta_at:self.theta_at + self.p].copy()
        znew = self._try_advance(z, meas, ref, T, Ts, y) if ok else None
        if znew is not None:
            self.z = self.discrete_update(znew)
            if not rejected:
                self.theta_good = theta_start
            self.fail_run = 0
            return T, (PA_WARN_OUTLIER if rejected else PA_OK)
        self.errors += 1
        self.fail_run += 1
        meas.frozen = True
        znew = self._try_advance(z, meas, ref, T, Ts, y) if ok else None
        if znew is not None:
            self.z = self.discrete_update(znew)
            return T, PA_ERR_STATE
        if self.fail_run > self.reinit_after:
            self.theta_good = np.array(self.theta0, float)
        # a blind joint restarts at its prediction if finite and in range (its last accepted
        # measurement is as old as the blind run)
        plausible = np.isfinite(yhat) & self._in_range(yhat)
        ypos = np.where(accept, y, np.where(plausible, yhat, self.y_last))
        self.z = self.restart(z, ypos, ref, self.theta_good.copy())
        self.recoveries += 1
        return T, PA_ERR_STATE

    def advance(self, meas: Measurement, ref: Reference, T, Ts: float):
        """Sampled mode: advance the state over one sample with y, r and T held (see module)."""
        if self.needs_acceleration and meas.qdd is None:
            raise ValueError(f"{self.name}: full-state baseline needs the measured acceleration")
        z = rk4_step(lambda _t, zz: self.derivative(zz, meas, ref, T), 0.0, self.z, Ts)
        self.z = self.discrete_update(z)

    def step(self, meas: Measurement, ref: Reference, Ts: float) -> np.ndarray:
        """Sampled mode: the (saturated) torque for this sample, then advance the state over
        Ts; the output-feedback controllers under the fault rules (``guarded_step``)."""
        if self.guarded:
            return self.guarded_step(meas, ref, Ts)
        T = saturate(self.torque(self.z, meas, ref), self.torque_limit)
        self.advance(meas, ref, T, Ts)
        return T

    # --- logging ------------------------------------------------------------------------
    def estimates(self, z) -> dict:
        """Named views of the state for logging: q_hat, qd_hat, theta_hat (and P)."""
        raise NotImplementedError
