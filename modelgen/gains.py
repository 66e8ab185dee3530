"""Model-based starting gains for the three controllers (plain numpy; docs/gains.md).

Inputs, all from the robot's own spec: the mass matrix M(q, theta0) at the *initial estimates*
(what the controller knows; the true values are unknown to its user) sampled over the joint
position ranges, the regressor Y at sampled motions, the sample time Ts and the encoder
resolution (`[sensors]`), and the actuator torque limits (`[limits] torque` or the URDF's
efforts). Output: one `GainSet` whose numbers go both into experiment files
(`pyadapt gains`) and into the generated C initialisers `<name>_<ctrl>_default_config()`
(modelgen/emit_defaults.py), so Python and firmware start from the same values.

The rules (the reasons and the failures that shaped them: docs/gains.md). m_i = max_q M_ii,
sigma = lsb / sqrt(12) (lsb = 2 pi / 2^bits), tau_i the torque limit (noise bounds are skipped
for a joint without one):

* bandwidth w_i = min(1 / (SAMPLES_PER_TAU Ts), sqrt(RHO tau_i / (10 m_i sigma)));
* Lee-Khalil: kp_i = me_i w_i^2, kv_i = 2 me_i w_i; eps = max(Ts, max_i 2 me_i w_i sigma /
  (RHO tau_i)) and w_i <= 1 / (5 eps); me_i = (1 / max_q (M^-1)_ii)^(1 - a) m_i^a with the
  largest a in [0, 1] for which max_q eig(M^-1 Kv) Ts <= LK_RATE_TS (bisection; all w_i
  scaled down if a = 0 breaks it); L1 = L2 = 1; lambda0 = min_i w_i / 4; T^s = tau_i;
* Craig: observer w_o,i = min(10 w_i, 1 / Ts, RHO tau_i / (2 m_i w_i sigma)), K1 = w_o,
  K2 = w_o^2 (damping 0.5); loop w_c,i = min(w_i, w_o,i / 5), kp = w_c^2, kv = 2 w_c,
  psi = w_c / 4 (SPR of (s + psi) / (s^2 + kv s + kp): 0 < psi < kv);
* EKF: kp, kv as Craig; bandwidth w_e,i = min(w_c,i, EKF_WO_TS / Ts);
  R_i = max(sigma^2 max(Ts, lsb / V_SLOW), da_i^2 / w_e,i^5) (quantisation as an intensity,
  or the model's own uncertainty: da_i^2 the sampled acceleration variance of parameter
  errors of relative variance P0_REL); Q1_i = m_i^2 w_e,i^4 R_i (a double integrator's
  steady-state filter then has its poles at w_e); P0 = that filter's steady state for q and
  qdot (sqrt(2) R w_e, sqrt(2) R w_e^3) and P0_THETA for theta; Q2 = P0_REL / DRIFT_TIME
  (theta parts times the parameter scale s_i);
* adaptation: Gamma_i = gamma s_i, s_i = max(|theta0_i|, 1e-2 max|theta0|)^2 (as
  pyadapt.controllers.base.parameter_scale), gamma such that the fastest quasi-static relative
  adaptation mode runs at min_i w_i / ADAPT_RATIO: Lee-Khalil u' = -gamma (Y D)^T Kv^-1 (Y D) u,
  Craig u' = -gamma (Y D)^T M^-1 Psi Kp^-1 M^-1 (Y D) u (D = diag(sqrt(s)), averaged over the
  sampled states: q in the ranges, |qdot| <= V_REF, |qdd| <= A_REF, for Craig plus the noise
  w_o^2 sigma of its observer's acceleration estimate);
* saturation_hold (Lee-Khalil, Craig) = 4 time constants 1 / w of the slowest joint's error
  loop, w = 2 kp / kv, in samples (saturation_hold()).

Gains are rounded to 4 significant digits, so the generated files stay byte-identical.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import SpecError

DEFAULT_TS = 0.002          # s, when the spec has no [sensors] Ts
DEFAULT_BITS = 16           # encoder bits, when the spec has no [sensors] encoder_bits
PRISMATIC_RANGE = (-0.5, 0.5)   # m, a prismatic joint without [limits] position / URDF limits
RHO = 0.02                  # torque-noise budget: fraction of the torque limit
SAMPLES_PER_TAU = 25        # samples per closed-loop time constant (w <= 1 / (25 Ts))
NO_LIMIT_SATURATION = 150.0  # Lee-Khalil T^s level of a robot without torque limits (the paper's)
V_SLOW = 0.1                # rad/s: the slow motion quantisation noise is correlated over
V_REF, A_REF = 0.5, 2.0     # rad/s, rad/s^2: the motions the adaptation rate is set for
P0_REL = 0.01               # relative parameter-error variance the EKF's R allows for (10 %)
P0_THETA = 0.001            # the EKF's initial relative parameter variance (P0 of theta)
DRIFT_TIME = 1000.0         # s: the EKF's parameter random walk doubles P0_REL over this time
LK_RATE_TS = 1.0            # max_q eig(M^-1 Kv) * Ts (RK4's real-axis limit is 2.79)
ADAPT_RATIO = 100.0         # fastest relative adaptation mode = min_i w_i / ADAPT_RATIO
EKF_WO_TS = 0.125           # EKF observer bandwidth <= EKF_WO_TS / Ts
SAMPLES = 200               # sampled joint states
SEED = 0
SENSOR_KEYS = {"Ts", "encoder_bits"}


@dataclass(frozen=True)
class Sensors:
    Ts: float = DEFAULT_TS
    encoder_bits: int = DEFAULT_BITS

    @property
    def lsb(self):
        return 2.0 * math.pi / 2 ** self.encoder_bits

    @property
    def sigma(self):
        """Standard deviation of the quantisation error, lsb / sqrt(12)."""
        return self.lsb / math.sqrt(12.0)


def load_sensors(path, table) -> Sensors:
    """The spec's optional [sensors] table: Ts (s) and encoder_bits (1..32)."""
    if not isinstance(table, dict):
        raise SpecError(path, "sensors", "expected a table")
    extra = sorted(set(table) - SENSOR_KEYS)
    if extra:
        raise SpecError(path, f"sensors.{extra[0]}",
                        f"unknown key (allowed: {', '.join(sorted(SENSOR_KEYS))})")
    Ts = table.get("Ts", DEFAULT_TS)
    if isinstance(Ts, bool) or not isinstance(Ts, (int, float)) or not (
            math.isfinite(Ts) and 0 < Ts <= 1.0):
        raise SpecError(path, "sensors.Ts", f"expected a sample time in (0, 1] s, got {Ts!r}")
    bits = table.get("encoder_bits", DEFAULT_BITS)
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 32:
        raise SpecError(path, "sensors.encoder_bits", f"expected an integer in 1..32, got {bits!r}")
    return Sensors(float(Ts), bits)


def load_position_limit(path, value, joints, chain):
    """[limits] position = [[lo, hi], ...] (one pair per joint), else the URDF's limits per
    joint, else None (the rules then use +-pi, or PRISMATIC_RANGE for prismatic joints)."""
    if value is None:
        if chain is not None and any(b.position_range for b in chain.bodies):
            return tuple(b.position_range for b in chain.bodies)
        return None
    n = len(joints)
    if not isinstance(value, list) or len(value) != n:
        raise SpecError(path, "limits.position", f"expected a list of {n} [lower, upper] pairs")
    out = []
    for i, pair in enumerate(value):
        key = f"limits.position[{i}]"
        if not (isinstance(pair, list) and len(pair) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in pair)):
            raise SpecError(path, key, f"expected [lower, upper] (two finite numbers), got {pair!r}")
        if not pair[0] < pair[1]:
            raise SpecError(path, key, f"lower {pair[0]} must be below upper {pair[1]}")
        out.append((float(pair[0]), float(pair[1])))
    return tuple(out)


def joint_ranges(spec) -> np.ndarray:
    """(n, 2) position ranges the rules sample M over."""
    given = spec.position_limit or (None,) * spec.n
    rows = []
    for t, r in zip(spec.joint_types, given):
        rows.append(r if r is not None else (PRISMATIC_RANGE if t == "prismatic"
                                             else (-math.pi, math.pi)))
    return np.array(rows, float)


def parameter_scale(theta0) -> np.ndarray:
    """s_i = max(|theta0_i|, 1e-2 max|theta0|)^2, as pyadapt.controllers.base.parameter_scale."""
    theta0 = np.asarray(theta0, float)
    floor = 1e-2 * max(float(np.abs(theta0).max()), 1e-12)
    return np.maximum(np.abs(theta0), floor) ** 2


def numeric_model(deriv):
    """(M(q, theta), Y(q, qd, v, a)) as numpy callables from a SymPy or CasADi derivation."""
    if deriv.backend == "casadi":
        import casadi as cs

        q, th = cs.vertcat(*deriv.q), cs.vertcat(*deriv.theta)
        Mf = cs.Function("M", [q, th], [deriv.M])
        Yf = cs.Function("Y", [q, cs.vertcat(*deriv.qd), cs.vertcat(*deriv.v),
                               cs.vertcat(*deriv.a)], [deriv.Y])
        return (lambda qq, tt: np.array(Mf(qq, tt), float),
                lambda qq, qd, v, a: np.array(Yf(qq, qd, v, a), float))
    import sympy as sp

    Ml = sp.lambdify([deriv.q, deriv.theta], deriv.M, "numpy")
    Yl = sp.lambdify([deriv.q, deriv.qd, deriv.v, deriv.a], deriv.Y, "numpy")
    n, p = deriv.n, deriv.p
    return (lambda qq, tt: np.broadcast_to(np.array(Ml(qq, tt), float), (n, n)).copy(),
            lambda qq, qd, v, a: np.broadcast_to(np.array(Yl(qq, qd, v, a), float), (n, p)).copy())


def _round(x, digits=4):
    """Round to `digits` significant digits (stable text across BLAS builds)."""
    x = np.asarray(x, float)
    out = np.array([float(f"{v:.{digits}g}") for v in np.ravel(x)])
    return out.reshape(x.shape) if x.ndim else float(out[0])


@dataclass
class GainSet:
    """Model-based gains of one robot (see the module docstring for the rules)."""

    name: str
    n: int
    p: int
    Ts: float
    encoder_bits: int
    theta0: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    torque_limit: np.ndarray          # zeros: none
    inertia: dict                     # sampled M statistics
    lk: dict = field(default_factory=dict)
    craig: dict = field(default_factory=dict)
    ekf: dict = field(default_factory=dict)
    gate: dict = field(default_factory=dict)   # measurement gate, every controller (gate_rules)

    def experiment_params(self, controller: str) -> dict:
        """The [params] table of an experiment file (pyadapt's config field names)."""
        g = {"lee-khalil": self.lk, "craig": self.craig, "ekf": self.ekf}[controller]
        g = {**g, **self.gate}
        if controller != "ekf":
            g.pop("gate_chi2", None)
        out = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in g.items()
               if k not in ("gamma_per_parameter", "Q2_per_parameter", "P0_per_state")}
        out["scale_by_initial"] = True
        return out

    def c_fields(self, kind: str) -> list:
        """(field, value) rows of the C config struct `<name>_<kind>_config` (kind lk, craig,
        ekf); arrays are per joint or per parameter, already scaled per parameter."""
        gate = self.gate
        common = [("torque_limit", self.torque_limit), ("theta0", self.theta0),
                  *((k, gate[k]) for k in ("y_min", "y_max", "y_jump", "y_stuck",
                                           "reinit_after"))]
        if kind == "lk":
            g = self.lk
            return [("gamma", g["gamma_per_parameter"]), ("kp", g["kp"]), ("kv", g["kv"]),
                    ("L1", g["L1"]), ("L2", g["L2"]), ("saturation", g["saturation"]),
                    *common, ("lower", self.lower), ("upper", self.upper),
                    ("lambda0", g["lambda0"]), ("epsilon", g["epsilon"]),
                    ("delta", g["delta"]), ("Ts", self.Ts),
                    ("saturation_hold", g["saturation_hold"])]
        if kind == "craig":
            g = self.craig
            return [("gamma", g["gamma_per_parameter"]), ("kp", g["kp"]), ("kv", g["kv"]),
                    ("psi", g["psi"]), ("K1", g["K1"]), ("K2", g["K2"]), *common,
                    ("lower", self.lower), ("upper", self.upper), ("delta", g["delta"]),
                    ("Ts", self.Ts), ("position_measured", 0),
                    ("saturation_hold", g["saturation_hold"])]
        if kind == "ekf":
            g = self.ekf
            return [("kp", g["kp"]), ("kv", g["kv"]), ("R", g["R"]), ("Q1", g["Q1"]),
                    ("Q2", g["Q2_per_parameter"]), ("P0", g["P0_per_state"]), *common,
                    ("lower", self.lower), ("upper", self.upper),
                    ("gate_chi2", gate["gate_chi2"]), ("Ts", self.Ts)]
        raise ValueError(f"unknown controller kind {kind!r}")


HOLD_TIME_CONSTANTS = 4.0  # saturation_hold: the clipped loop's settling, in time constants


def saturation_hold(kp, kv, Ts) -> int:
    """Samples Lee-Khalil's and Craig's adaptation stays frozen after a clipped torque
    (saturation_hold, csrc/pa_step.h): HOLD_TIME_CONSTANTS time constants 1 / w of the slowest
    joint's error loop, w = 2 kp / kv (kp = m w^2, kv = 2 m w: critically damped at w, as the
    rules above set them); 0 when no joint has kp, kv > 0."""
    kp, kv = np.broadcast_arrays(np.asarray(kp, float), np.asarray(kv, float))
    w = [2.0 * a / b for a, b in zip(np.ravel(kp), np.ravel(kv)) if a > 0 and b > 0]
    return int(math.ceil(HOLD_TIME_CONSTANTS / min(w) / Ts - 1e-9)) if w else 0


JUMP_GATE = 0.5        # rad: largest accepted |y - prediction| (a quarter of a prismatic range)
STUCK_FRACTION = 0.1   # of the jump gate: reference motion that must change an honest reading
REINIT_SECONDS = 2.5   # rejections in a row before re-initialising from the measurement
CHI2_GATE = 100.0      # EKF innovation gate: a 10-sigma sample on one joint


def gate_rules(spec, Ts) -> dict:
    """Measurement gate of every controller (csrc/pa_step.h): the position range where the spec
    or URDF gives one (widened by 5 % of its span; none otherwise: a continuous joint may wrap),
    a jump gate of 0.5 rad (a quarter of the range for narrower joints), the stuck-sensor test at
    a tenth of it, re-initialisation after 2.5 s of rejections and the EKF's chi-square gate."""
    ranges = joint_ranges(spec)
    given = spec.position_limit or (None,) * spec.n
    span = ranges[:, 1] - ranges[:, 0]
    lo = np.where([g is not None for g in given], ranges[:, 0] - 0.05 * span, 0.0)
    hi = np.where([g is not None for g in given], ranges[:, 1] + 0.05 * span, 0.0)
    jump = np.minimum(JUMP_GATE, 0.25 * span)
    return {"y_min": _round(lo), "y_max": _round(hi), "y_jump": _round(jump),
            "y_stuck": _round(STUCK_FRACTION * jump),
            "reinit_after": int(math.ceil(REINIT_SECONDS / Ts)), "gate_chi2": CHI2_GATE}


def _sampled_states(ranges, n, rng, samples):
    q = rng.uniform(ranges[:, 0], ranges[:, 1], (samples, n))
    qd = rng.uniform(-V_REF, V_REF, (samples, n))
    qdd = rng.uniform(-A_REF, A_REF, (samples, n))
    return q, qd, qdd


def model_based_gains(spec, deriv, samples: int = SAMPLES, seed: int = SEED) -> GainSet:
    """Apply the rules of the module docstring to one derived spec."""
    n, p = spec.n, spec.p
    sensors = spec.sensors or Sensors()
    Ts, sigma = sensors.Ts, sensors.sigma
    theta0 = np.array([prm.initial for prm in spec.parameters], float)
    lower = np.array([prm.bounds[0] for prm in spec.parameters], float)
    upper = np.array([prm.bounds[1] for prm in spec.parameters], float)
    tau = np.array(spec.torque_limit, float) if spec.torque_limit else np.zeros(n)
    Mfun, Yfun = numeric_model(deriv)
    ranges = joint_ranges(spec)
    rng = np.random.default_rng(seed)
    qs, qds, qdds = _sampled_states(ranges, n, rng, samples)
    Ms = np.array([Mfun(q, theta0) for q in qs])
    diag = np.diagonal(Ms, axis1=1, axis2=2)
    eigs = np.linalg.eigvalsh(Ms)
    if not eigs.min() > 0:
        raise SpecError(spec.path, "parameters", "M(q) at the initial estimates is not positive "
                        f"definite over the joint ranges (smallest eigenvalue {eigs.min():.3g}): "
                        "no model-based gains")
    m = diag.max(axis=0)
    inertia = {"diag_min": _round(diag.min(axis=0), 6), "diag_max": _round(m, 6),
               "eig_min": _round(eigs.min(), 6), "eig_max": _round(eigs.max(), 6),
               "samples": samples, "ranges": ranges.tolist()}

    limited = tau > 0
    w_sample = 1.0 / (SAMPLES_PER_TAU * Ts)
    w = np.full(n, w_sample)
    w[limited] = np.minimum(w[limited], np.sqrt(RHO * tau[limited] / (10.0 * m[limited] * sigma)))
    # Lee-Khalil's torque gains act through M^-1 in its observer (Eq. 12 drives it with the
    # control law at its own state): per joint the effective inertia 1 / max_q (M^-1)_ii (the
    # joint's inertia with the others free), below M_ii where the joints are coupled
    Minv_diag = np.array([np.diag(np.linalg.inv(M)) for M in Ms])
    m_eff = 1.0 / Minv_diag.max(axis=0)
    w_lk = np.full(n, w_sample)
    w_lk[limited] = np.minimum(w_lk[limited], np.sqrt(RHO * tau[limited] /
                                                      (10.0 * m_eff[limited] * sigma)))
    # one eps for all joints, >= Ts and >= each joint's noise bound
    eps_noise = np.where(limited, 2.0 * m_eff * w_lk * sigma / (RHO * np.where(limited, tau, 1.0)),
                         0.0)
    eps = _round(max(Ts, float(eps_noise.max())))
    w_lk = np.minimum(w_lk, 1.0 / (5.0 * eps))
    # the observer's fastest torque-feedback mode, max_q eig(M^-1 Kv), inside RK4's region
    # with margin (rate * Ts <= LK_RATE_TS): the inertias are raised from m_eff towards the
    # diagonal's maximum, m = m_eff^(1 - a) m_max^a, with the largest a that keeps the bound
    # (bisection), and if even m_eff breaks it all bandwidths are scaled down together
    def rate(mm, ww):
        return max(float(np.max(np.real(np.linalg.eigvals(np.linalg.solve(M, np.diag(
            2.0 * mm * ww)))))) for M in Ms)

    lo, hi = 0.0, 1.0
    if rate(m, w_lk) * Ts <= LK_RATE_TS:
        lo = 1.0
    else:
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            if rate(m_eff ** (1 - mid) * m ** mid, w_lk) * Ts <= LK_RATE_TS:
                lo = mid
            else:
                hi = mid
    m_eff = m_eff ** (1 - lo) * m ** lo
    w_lk = w_lk * min(1.0, LK_RATE_TS / (rate(m_eff, w_lk) * Ts))
    # the noise bound on eps with the final inertias (raising them raises kv)
    eps_noise = np.where(limited, 2.0 * m_eff * w_lk * sigma / (RHO * np.where(limited, tau, 1.0)),
                         0.0)
    eps = _round(max(eps, float(eps_noise.max())))
    w_lk = _round(np.minimum(w_lk, 1.0 / (5.0 * eps)))
    kp_lk, kv_lk = _round(m_eff * w_lk ** 2), _round(2.0 * m_eff * w_lk)
    lambda0 = _round(w_lk.min() / 4.0)
    sat = np.where(limited, tau, NO_LIMIT_SATURATION)
    # Craig / EKF: observer 10x faster than the loop, inside RK4's region, noise-bounded
    w_o = np.minimum(10.0 * w, 1.0 / Ts)
    w_o[limited] = np.minimum(w_o[limited], RHO * tau[limited] / (2.0 * m[limited] * w[limited]
                                                                   * sigma))
    w_c = _round(np.minimum(w, w_o / 5.0))
    w_o = _round(w_o)
    kp_c, kv_c = _round(w_c ** 2), _round(2.0 * w_c)
    psi = _round(w_c / 4.0)

    # adaptation: the fastest quasi-static relative mode at w_a
    s = parameter_scale(theta0)
    D = np.sqrt(s)
    A_lk = np.zeros((p, p))
    A_c = np.zeros((p, p))
    acc_var = np.zeros(n)     # acceleration variance from parameter errors of variance P0_REL
    # Craig's regressor takes the observer's acceleration estimate v + K2 (y - q_hat), whose
    # quantisation noise has an rms of about w_o^2 sigma
    acc_noise = rng.normal(0.0, 1.0, (samples, n)) * (w_o ** 2 * sigma)
    for q, qd, qdd, M, a_n in zip(qs, qds, qdds, Ms, acc_noise):
        YD = Yfun(q, qd, qd, qdd) * D
        A_lk += YD.T @ (YD / kv_lk[:, None])
        MinvYD = np.linalg.solve(M, YD)
        acc_var += P0_REL * np.sum(MinvYD ** 2, axis=1)
        MinvYD = np.linalg.solve(M, Yfun(q, qd, qd, qdd + a_n) * D)
        A_c += MinvYD.T @ ((psi / kp_c)[:, None] * MinvYD)
    acc_var /= samples
    w_a = w_c.min() / ADAPT_RATIO
    top_lk = np.linalg.eigvalsh(A_lk / samples).max()
    top_c = np.linalg.eigvalsh(A_c / samples).max()
    gamma_lk = _round(w_a / top_lk) if top_lk > 0 else 1.0
    gamma_c = _round(w_a / top_c) if top_c > 0 else 1.0

    # EKF: its covariance equation is stiffer than Craig's fixed observer (the measurement term
    # -P H^T R^-1 H P linearises to rate 2 P_qq / R ~ 2 sqrt(2) w_o, and P_qq overshoots its
    # steady state while the parameters are uncertain): its bandwidth is capped at EKF_WO_TS / Ts
    w_e = _round(np.minimum(w_c, EKF_WO_TS / Ts))
    # quantisation error is white only while the joint crosses an LSB every sample; at speed v
    # it stays put for lsb / v: intensity sigma^2 max(Ts, lsb / V_SLOW)
    R_quant = sigma ** 2 * max(Ts, sensors.lsb / V_SLOW)
    R = _round(np.maximum(R_quant, acc_var / w_e ** 5))
    Q1 = _round(m ** 2 * w_e ** 4 * R)
    # q, qdot: the steady-state covariance of that filter, P_qq = sqrt(2) R w_o,
    # P_vv = sqrt(2) R w_o^3 (starting far above it makes the first Riccati steps, at rate
    # P_qq / R, leave RK4's stability region)
    P0 = _round(np.concatenate([math.sqrt(2.0) * R * w_e, math.sqrt(2.0) * R * w_e ** 3,
                                np.full(p, P0_THETA)]))
    Q2 = _round(P0_REL / DRIFT_TIME)
    P0_state = P0.copy()
    P0_state[2 * n:] *= s

    gs = GainSet(name=spec.name, n=n, p=p, Ts=Ts, encoder_bits=sensors.encoder_bits,
                 theta0=theta0, lower=lower, upper=upper, torque_limit=tau, inertia=inertia,
                 gate=gate_rules(spec, Ts))
    gs.lk = {"gamma": gamma_lk, "kp": kp_lk, "kv": kv_lk, "lambda0": lambda0, "epsilon": eps,
             "L1": np.ones(n), "L2": np.ones(n), "saturation": sat, "delta": 0.05,
             "saturation_hold": saturation_hold(kp_lk, kv_lk, Ts),
             "gamma_per_parameter": gamma_lk * s}
    gs.craig = {"gamma": gamma_c, "kp": kp_c, "kv": kv_c, "psi": psi, "K1": w_o,
                "K2": _round(w_o ** 2), "delta": 0.1,
                "saturation_hold": saturation_hold(kp_c, kv_c, Ts),
                "gamma_per_parameter": gamma_c * s}
    gs.ekf = {"kp": kp_c, "kv": kv_c, "R": R, "Q1": Q1, "Q2": Q2, "P0": P0,
              "R_kind": "intensity", "Q2_per_parameter": Q2 * s, "P0_per_state": P0_state}
    return gs
