"""Closed-loop simulation: true plant (RK4), sensor, reference trajectory and one controller.
The plant is `pyadapt.sim.plant.RigidPlant` unless another plant is given (the lab twin).

Plant: Eq. (1) with the spec's true parameters, qdd = M^-1 (T - C qd - G), integrated by RK4;
the applied torque is saturated at the spec's actuator limits (`[limits] torque`), and
controllers are given that applied torque.

Modes (see pyadapt.controllers.base for the controller side):
* ``sampled``: every Ts the position is measured, the controller computes T_k (held, zero-order
  hold) and advances its state by one RK4 step with inputs held; the plant is integrated over
  the sample with ``plant_substeps`` RK4 steps.
* ``continuous``: plant and controller form one ODE integrated by RK4 with step
  Ts / plant_substeps; the torque is recomputed at every stage; the reference is evaluated at
  the stage times; the additive measurement noise w_k is drawn once per step and held
  (quantisation is applied to the stage's position).

A run stops early and is marked diverged when the tracking error exceeds
``divergence_error`` rad or the plant's state becomes non-finite (a controller fault does not
stop it: the step's status is logged, see pyadapt.controllers.base for the fault rules).

Sensor faults (`pyadapt.studies.faults`) are two steps x n arrays applied to the measurement after the
noise, identically in both backends: where ``hold`` is set the previous sample's y_i repeats,
elsewhere ``fault`` is added (NaN, +-Inf and huge values pass through).

A plant change (``theta_switch = (k, theta_after)``, e.g. a payload, `pyadapt.sim.payload`) makes the
plant run at theta_after from sample k on (the step from t_k to t_k+1 included), identically in
both backends; the controller is not told.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pyadapt.controllers.base import Measurement, Reference, saturate
from pyadapt.sim.divergence import c_stop_reason, failed_step_reason, stop_reason
from pyadapt.integrate import rk4_step
from pyadapt.sim.plant import RigidPlant


@dataclass
class SimConfig:
    Ts: float = 1e-3
    duration: float = 100.0
    mode: str = "sampled"            # "sampled" | "continuous"
    plant_substeps: int = 1
    divergence_error: float = 10.0   # rad
    log_every: int = 1               # keep every k-th sample in the time series


@dataclass
class SimResult:
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_des: np.ndarray
    qd_des: np.ndarray
    torque: np.ndarray
    theta_hat: np.ndarray
    estimates: dict = field(default_factory=dict)  # q_hat / qd_hat / e_hat ... time series
    diverged: bool = False
    diverged_at: float | None = None
    Ts: float = 1e-3
    status: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # every step's status
    outliers: int = 0            # samples with a rejected joint
    recoveries: int = 0          # re-initialisations from the measurement
    diverged_reason: str | None = None   # what stopped the run (pyadapt.sim.divergence)
    plant_log: dict = field(default_factory=dict)   # the plant's own series (Plant.record)

    @property
    def error(self):
        """Tracking error e = q - q_d."""
        return self.q - self.q_des


class _Loop:
    """One closed loop's pieces; `sampled_step` and `continuous_step` advance one sample.
    `stepper` is the controller or its C twin (NativeController), which steps it."""

    def __init__(self, model, controller, stepper, plant, cfg, refs):
        self.model, self.c, self.stepper, self.plant, self.cfg = (model, controller, stepper,
                                                                  plant, cfg)
        self.n = model.n
        self.limit = model.torque_limit
        self.m = int(cfg.plant_substeps)
        self.h = cfg.Ts / self.m
        self.rq, self.rqd, self.rqdd = refs

    def ref(self, j):  # j indexes the half-step grid of the fine step h
        return Reference(self.rq[j], self.rqd[j], self.rqdd[j])

    def _meas(self, y, qd):
        return Measurement(y, qd if self.c.needs_velocity else None)

    def _torque(self, z, meas, ref):
        return saturate(self.c.torque(z, meas, ref), self.limit)

    def sampled_step(self, k, s, y):
        c, plant = self.c, self.plant
        ref = self.ref(2 * self.m * k)
        meas = self._meas(y, plant.velocity(s).copy())
        if c.guarded:
            T = self.stepper.step(meas, ref, self.cfg.Ts)
        else:
            T = self._torque(c.z, meas, ref)
            if not np.all(np.isfinite(T)):
                raise FloatingPointError("non-finite torque")
            if c.needs_acceleration:
                meas.qdd = plant.acceleration(s, T)
            c.advance(meas, ref, T, self.cfg.Ts)
        return plant.advance(s, T, self.cfg.Ts), T

    def continuous_step(self, k, s, y):
        c, n, h = self.c, self.n, self.h
        q, qd = s[:n], s[n:]
        noise = None if self.plant.sensor.kind == "quantize" else y - q
        j0 = 2 * self.m * k
        T_out = self._torque(c.z, self._meas(y, qd), self.ref(j0))
        s = np.concatenate([q, qd, c.z])
        for i in range(self.m):
            jj = j0 + 2 * i
            stage_ref = {0.0: self.ref(jj), 0.5 * h: self.ref(jj + 1), h: self.ref(jj + 2)}

            def rhs(tau, st, stage_ref=stage_ref):
                qq, vv, zz = st[:n], st[n:2 * n], st[2 * n:]
                r = stage_ref[tau]
                yy = self.plant.sensor.measure(qq) if noise is None else qq + noise
                meas = self._meas(yy, vv)
                TT = self._torque(zz, meas, r)
                acc = self.model.forward_dynamics(qq, vv, TT, self.plant.theta)
                meas.qdd = acc
                return np.concatenate([vv, acc, c.derivative(zz, meas, r, TT)])

            s = rk4_step(rhs, 0.0, s, h)
            s[2 * n:] = c.discrete_update(s[2 * n:])
        c.z = s[2 * n:]
        return s[:2 * n], T_out


def apply_fault(k, y, yprev, faults):
    """The measurement y of sample k under the sensor faults (fault, hold) (in place)."""
    fault, hold = faults
    for i in range(len(y)):
        if hold is not None and hold[k, i]:
            y[i] = yprev[i]
        elif fault is not None:
            y[i] += fault[k, i]
    return y


def simulate(model, controller, trajectory, sensor, cfg: SimConfig, theta_plant=None,
             q0=None, progress=False, backend="python", real="double",
             faults=None, theta_switch=None, plant=None, s0=None) -> SimResult:
    """Run one closed loop; returns the logged time series (logged at the sample instants:
    the state at t_k and the torque applied over [t_k, t_k+1)).

    backend="c" runs the whole loop (controller step and plant RK4) in the generated C core
    (sampled mode only; `real` selects its double or float build); "python" is the reference.
    faults: None or (fault, hold) arrays of shape (steps, n); theta_switch: None or
    (k, theta_after), the plant's parameters from sample k on (module docstring).

    plant: None for the rigid-body plant of Eq. (1) at theta_plant (`RigidPlant` with `sensor`),
    or another plant (`pyadapt.sim.plant`, e.g. the lab twin) started at state s0, sampled
    mode only; with backend="c" the C step of the controller is then driven from this loop."""
    if cfg.mode not in ("sampled", "continuous"):
        raise ValueError(f"mode must be 'sampled' or 'continuous', got {cfg.mode!r}")
    if backend not in ("python", "c"):
        raise ValueError(f"backend must be 'python' or 'c', got {backend!r}")
    if plant is not None and (cfg.mode != "sampled" or faults is not None
                              or theta_switch is not None or s0 is None):
        raise ValueError("a plant other than the rigid model needs s0 and runs in the sampled "
                         "mode, without faults or a parameter switch")
    if backend == "c" and plant is None:
        return _simulate_c(model, controller, trajectory, sensor, cfg, theta_plant, q0, real,
                           faults, theta_switch)
    theta = model.theta_true if theta_plant is None else np.asarray(theta_plant, float)
    steps = int(round(cfg.duration / cfg.Ts))
    m = int(cfg.plant_substeps)
    grid = np.arange(2 * m * steps + 1) * (0.5 * cfg.Ts / m)
    refs = trajectory.evaluate(grid)
    if plant is None:
        plant = RigidPlant(model, theta, sensor, m)
        s = plant.initial_state(refs[0][0] if q0 is None else q0)
    else:
        s = np.asarray(s0, float).copy()
    stepper = controller
    if backend == "c":   # the C step of the same controller, driven sample by sample
        from pyadapt.native.bindings import NativeController
        stepper = NativeController(model, controller, cfg.Ts, real)
    loop = _Loop(model, controller, stepper, plant, cfg, refs)
    advance = loop.sampled_step if cfg.mode == "sampled" else loop.continuous_step
    # the observers start at the first measurement, at rest (RigidPlant: no noise drawn for it)
    stepper.reset(plant.initial_measurement(s), loop.ref(0))
    n = model.n
    keep = max(1, int(cfg.log_every))
    nlog = (steps + keep - 1) // keep
    log_t = np.empty(nlog)
    log_q, log_qd, log_qdes, log_qddes, log_T = (np.empty((nlog, n)) for _ in range(5))
    est_log, plant_log = {}, {}
    diverged, diverged_at, reason = False, None, None

    iterator = range(steps)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, desc=f"{controller.name} {cfg.mode}", unit="step",
                        mininterval=0.5, leave=False)
    stored = 0
    statuses = np.zeros(steps, dtype=int)
    ndone = 0
    yprev = plant.position(s).copy()
    switch, theta_after = (steps, theta) if theta_switch is None else \
        (int(theta_switch[0]), np.asarray(theta_switch[1], float))
    for k in iterator:
        if k == switch:   # the plant picks up the payload
            plant.theta = theta_after
        z_before = stepper.z
        y = plant.measure(s)
        if faults is not None:
            with np.errstate(invalid="ignore", over="ignore"):
                y = apply_fault(k, np.array(y, float), yprev, faults)
            yprev = y.copy()
        try:
            s_next, T = advance(k, s, y)
        except (np.linalg.LinAlgError, FloatingPointError) as exc:
            # e.g. an estimated mass matrix that is no longer positive definite
            diverged, diverged_at = True, k * cfg.Ts
            reason = failed_step_reason(exc)
            break
        statuses[k] = stepper.last_status
        ndone = k + 1
        if k % keep == 0:
            log_t[stored] = k * cfg.Ts
            log_q[stored], log_qd[stored] = plant.position(s), plant.velocity(s)
            log_T[stored] = T
            log_qdes[stored], log_qddes[stored] = refs[0][2 * m * k], refs[1][2 * m * k]
            for key, val in controller.estimates(z_before).items():
                if key == "P":
                    key, val = "P_diag", np.diag(val)
                est_log.setdefault(key, np.empty((nlog, np.size(val))))[stored] = val
            for key, val in plant.record(s, T).items():
                plant_log.setdefault(key, np.empty((nlog, np.size(val))))[stored] = val
            stored += 1
        s = s_next
        reason = stop_reason(model, stepper.z, plant.position(s), plant.velocity(s),
                             refs[0][2 * m * (k + 1)], cfg.divergence_error)
        if reason:
            diverged, diverged_at = True, (k + 1) * cfg.Ts
            break
    sl = slice(0, stored)
    est = {k: v[sl] for k, v in est_log.items()}
    counts = stepper.counters if backend == "c" else {"outliers": controller.outliers,
                                                      "recoveries": controller.recoveries}
    theta_hat = est.get("theta_hat", np.tile(model.theta_true, (stored, 1)))
    return SimResult(t=log_t[sl], q=log_q[sl], qd=log_qd[sl], q_des=log_qdes[sl],
                     qd_des=log_qddes[sl], torque=log_T[sl], theta_hat=theta_hat, estimates=est,
                     diverged=diverged, diverged_at=diverged_at, Ts=cfg.Ts * keep,
                     status=statuses[:ndone], outliers=counts["outliers"],
                     recoveries=counts["recoveries"], diverged_reason=reason,
                     plant_log={k: v[sl] for k, v in plant_log.items()})


def _simulate_c(model, controller, trajectory, sensor, cfg, theta_plant, q0, real, faults=None,
                theta_switch=None):
    """simulate() on the C core: same reference, same noise sequence, same logs."""
    from pyadapt.native.bindings import NativeController

    if cfg.mode != "sampled":
        raise ValueError("the C core implements the sampled mode only")
    n = model.n
    theta = model.theta_true if theta_plant is None else np.asarray(theta_plant, float)
    steps = int(round(cfg.duration / cfg.Ts))
    t = np.arange(steps + 1) * cfg.Ts
    rq, rqd, rqdd = trajectory.evaluate(t)
    ref = np.concatenate([rq, rqd, rqdd], axis=1)
    q_start = rq[0].copy() if q0 is None else np.asarray(q0, float)
    native = NativeController(model, controller, cfg.Ts, real)
    native.reset(q_start, Reference(rq[0], rqd[0], rqdd[0]))
    noise, lsb = None, 0.0
    if sensor.kind == "uniform":   # the same draws, in the same order, as the Python loop
        noise = np.array([sensor.measure(np.zeros(n)) for _ in range(steps)])
    elif sensor.kind == "quantize":
        lsb = sensor.lsb
    fault, hold = faults if faults is not None else (None, None)
    keep = max(1, int(cfg.log_every))
    done, q, qd, tau, Z, status = native.simulate(theta, ref, noise, lsb, q_start, steps,
                                                  cfg.plant_substeps, cfg.divergence_error,
                                                  fault=fault, hold=hold, z_every=keep,
                                                  theta_switch=theta_switch)
    counters = native.counters
    sl = slice(0, done, keep)
    est = {}
    for row in Z:
        for key, val in controller.estimates(row).items():
            if key == "P":
                key, val = "P_diag", np.diag(val)
            est.setdefault(key, []).append(np.ravel(val))
    est = {k: np.array(v) for k, v in est.items()}
    est["z"] = Z
    theta_hat = est.get("theta_hat", np.tile(model.theta_true, (len(t[sl]), 1)))
    return SimResult(t=t[:done][::keep], q=q[sl], qd=qd[sl], q_des=rq[:done][::keep],
                     qd_des=rqd[:done][::keep], torque=tau[sl], theta_hat=theta_hat,
                     estimates=est, diverged=native.last_diverged,
                     diverged_at=done * cfg.Ts if native.last_diverged else None,
                     Ts=cfg.Ts * keep, status=status, outliers=counters["outliers"],
                     recoveries=counters["recoveries"],
                     diverged_reason=c_stop_reason(model, q, qd, rq, tau, Z, done, steps,
                                                   cfg.divergence_error)
                     if native.last_diverged else None)
