"""Sensor-fault injection and the fault campaign (`pyadapt faults`).

A fault episode corrupts the position measurement of some joints for `samples` samples from
`start` seconds on, inside an otherwise unchanged closed loop (same seed, same trajectory):

    nan, +inf, -inf        the sample is NaN / +Inf / -Inf (a dropped or garbled word)
    +1e300, -1e300         a huge finite burst
    stuck                  the sensor repeats its last value
    jump+1000, jump+1      the sample is offset by +1000 / +1 rad (m for prismatic joints)

Each is compared with its clean twin (the same run without the fault). An episode *recovers*
when, after the fault ends at t_end,
  * every step from t_end + `ok_within` (0.5 s) on returns PA_OK (or the EKF's
    PA_WARN_COVARIANCE, which the clean twin may return too), and `recovery_time` is the time
    from t_end to the first step of that tail;
  * the tracking error is back: max |e| over [t_end + `settle`, t_end + `settle` + 1 s]
    (settle = 2 s) is at most 2x the clean twin's over the same window, with a floor of
    2 encoder steps for runs whose clean error is at the quantisation level;
  * theta_hat stayed inside its bounds ([a - delta, b + delta] for Lee-Khalil and Craig, whose
    laws keep it there, [a, b] for the EKF, which clips) and torque and estimates stayed finite
    at every sample, during the fault too.

Each row also carries the plant's open-loop growth rate at the fault's start
(`open_loop_rate`) and the blind amplification exp(rate x fault length): beyond
`HORIZON_GAIN` (100) the fault outlasts what any controller without a measurement can ride
out, since an uncorrected deviation (quantisation, a parameter error of 0.1 %) grows past the
arm's workspace; the table counts the episodes within and beyond that horizon apart.

The runs use the C core (`simulate(backend="c")`) with the gate settings of `guard_params`:
the experiment's gains (the bundled experiment file; for any other robot or spec path the
model-based starting gains of `pyadapt gains`) plus a position gate (range: the reference's
span +- 1 rad; jump: 0.5 rad from the prediction; stuck: no change while the reference moved
4 encoder steps, or 0.005 rad for a sensor without quantisation, unless the experiment sets
its own y_stuck, as the model-based gains do), re-initialisation after 2.5 s of consecutive
rejections (longer than the longest fault, so that a jump is never mistaken for a move), for
Lee-Khalil and Craig
the adaptation frozen for 4 loop time constants after a clipped torque (saturation_hold, the
rule of `pyadapt gains`) and, for the EKF, an innovation gate of chi2 = 100.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from modelgen.gains import saturation_hold
from pyadapt.studies.experiment import load_experiment
from pyadapt.status import PA_OK, PA_WARN_COVARIANCE, status_counts

from pyadapt.paths import EXPERIMENTS
ROBOTS = ("planar2", "carleton", "arm3", "ur5")
CONTROLLERS = ("lee-khalil", "craig", "ekf")
KINDS = {"nan": math.nan, "+inf": math.inf, "-inf": -math.inf, "+1e300": 1e300,
         "-1e300": -1e300, "stuck": None, "jump+1000": 1000.0, "jump+1": 1.0}
DURATIONS = (1, 10, 100, 1000)
START = 5.0          # s: the fault begins after the start-up transient
OK_WITHIN = 0.5      # s after the fault: statuses back to PA_OK
SETTLE = 2.0         # s after the fault: tracking error back within 2x the clean twin's
WINDOW = 1.0         # s: length of the error window
FLOOR_LSB = 2        # error floor in encoder steps
JUMP_GATE = 0.5      # rad (m): largest accepted |y - prediction|
STUCK_GATE = 0.005   # rad (m): reference motion that must change an honest reading (0.02 let
                     # a 0.2 s stuck sensor go unseen while the arm drifted 0.09 rad)
STUCK_LSB = 4        # ... for a quantised sensor: that many encoder steps (0.005 rad was 200
                     # steps of ur5's 18-bit encoder: 25 ms unseen while the law pushed the arm;
                     # 8 steps lost 9 episodes to false alarms in recoveries)
RANGE_MARGIN = 1.0   # rad (m) beyond the reference's span
REINIT_SECONDS = 2.5
CHI2_GATE = 100.0


@dataclass(frozen=True)
class Episode:
    robot: str
    controller: str
    fault: str           # a key of KINDS, or "clean"
    samples: int         # duration in samples (0 for the clean twin)
    joints: str = "0"    # "0": the first joint; "all": every joint at once
    integrator: str = "rk4"   # the controller's (experiment files' `integrator`)

    @property
    def id(self):
        tail = "" if self.integrator == "rk4" else f"/{self.integrator}"
        return f"{self.robot}/{self.controller}/{self.fault}/{self.samples}/{self.joints}{tail}"


def fault_arrays(kind, start_step, samples, steps, n, joints="0"):
    """(fault, hold) arrays (steps x n) of one episode for pyadapt.sim.simulate."""
    fault = np.zeros((steps, n))
    hold = np.zeros((steps, n), dtype=np.uint8)
    cols = slice(None) if joints == "all" else [int(joints)]
    rows = slice(start_step, min(steps, start_step + samples))
    if KINDS[kind] is None:
        hold[rows, cols] = 1
    else:
        fault[rows, cols] = KINDS[kind]
    return fault, hold


def guard_params(exp, model):
    """The campaign's gate settings for one experiment (module docstring)."""
    from pyadapt.trajectories import make_trajectory

    t = np.linspace(0.0, exp.duration, 2001)
    q_d = make_trajectory(exp.trajectory, model.n).evaluate(t)[0]
    sensor = exp.make_sensor()
    stuck = STUCK_LSB * sensor.lsb if sensor.kind == "quantize" else STUCK_GATE
    stuck = exp.params.get("y_stuck", stuck)   # the experiment's own (model-based gains: y_jump/10)
    return {"y_min": (q_d.min(axis=0) - RANGE_MARGIN).tolist(),
            "y_max": (q_d.max(axis=0) + RANGE_MARGIN).tolist(),
            "y_jump": JUMP_GATE, "y_stuck": stuck,
            "reinit_after": int(math.ceil(REINIT_SECONDS / exp.Ts)),
            **({"gate_chi2": CHI2_GATE} if exp.controller == "ekf" else
               {"saturation_hold": _hold(exp, model)})}


def _hold(exp, model) -> int:
    """saturation_hold of Lee-Khalil or Craig from the controller's own kp, kv per joint."""
    ctrl = exp.make_controller(model)
    return saturation_hold(ctrl.kp, ctrl.kv, exp.Ts)


def campaign_experiment(robot: str, controller: str):
    """The experiment a campaign runs for a robot: the bundled experiments/<robot>_<ctrl>.toml
    where there is one, else (any other bundled robot or spec path) its model-based starting
    gains on the default trajectory (`pyadapt gains`)."""
    path = EXPERIMENTS / f"{robot}_{controller.replace('-', '_')}.toml"
    if path.is_file():
        return load_experiment(path)
    from pyadapt.studies.gains import gains_experiment
    return gains_experiment(robot, controller)


def episode_experiment(ep: Episode, longest: int):
    """The experiment of an episode: the robot's campaign experiment, the campaign's gates, a
    run long enough for the longest fault plus the settle window."""
    exp = campaign_experiment(ep.robot, ep.controller)
    model = exp.model()
    params = {**exp.params, **guard_params(exp, model)}
    duration = START + longest * exp.Ts + SETTLE + WINDOW + 0.01
    return dataclasses.replace(exp, params=params, duration=duration,
                               integrator=ep.integrator), model


def run_episode(ep: Episode, longest: int = max(DURATIONS), backend="c"):
    """Simulate one episode; returns (SimResult, experiment, model)."""
    from pyadapt.sim.simulate import simulate
    from pyadapt.trajectories import make_trajectory

    exp, model = episode_experiment(ep, longest)
    steps = int(round(exp.duration / exp.Ts))
    faults = None
    if ep.fault != "clean":
        faults = fault_arrays(ep.fault, int(round(START / exp.Ts)), ep.samples, steps, model.n,
                              ep.joints)
    result = simulate(model, exp.make_controller(model), make_trajectory(exp.trajectory, model.n),
                      exp.make_sensor(), exp.sim_config(), backend=backend, faults=faults)
    return result, exp, model


HORIZON_GAIN = 100.0  # blind amplification beyond which an episode is past the open-loop horizon


def open_loop_rate(model, q, joints=None) -> float:
    """Largest growth rate (1/s) of the blind joints b (default: all) of the plant held by its
    gravity torque at q, linearised about (q, 0) with the other joints held where they are (their
    sensors still close their loops): the largest real part of the eigenvalues of
    [[0, I], [-M_bb^-1 (dG/dq)_bb, 0]] (true parameters; friction, which only damps, left out).
    A controller without a measurement cannot correct a deviation of those joints, which grows
    like exp(rate t): all joints of arm3 and ur5 at the campaign's fault state about 6 and
    5 /s, a doubling every 0.1-0.15 s."""
    q = np.asarray(q, float)
    n, h, theta = model.n, 1e-6, model.theta_true
    b = list(range(n)) if joints is None else list(joints)
    dG = np.column_stack([(model.gravity(q + h * e, theta) - model.gravity(q - h * e, theta))
                          / (2 * h) for e in np.eye(n)])[np.ix_(b, b)]
    M = model.mass_matrix(q, theta)[np.ix_(b, b)]
    k = len(b)
    A = np.block([[np.zeros((k, k)), np.eye(k)], [-np.linalg.solve(M, dG), np.zeros((k, k))]])
    return max(0.0, float(np.linalg.eigvals(A).real.max()))


def _window_error(result, t0, t1):
    sel = (result.t >= t0) & (result.t < t1)
    return float(np.abs(result.error[sel]).max()) if sel.any() else math.inf


def evaluate(ep: Episode, result, clean, exp, model) -> dict:
    """One row of the campaign table (module docstring for the criteria)."""
    Ts = exp.Ts
    t_end = START + ep.samples * Ts
    k_end = int(round(t_end / Ts))
    status = result.status
    good = (status == PA_OK) | (status == PA_WARN_COVARIANCE)
    bad = np.nonzero(~good[k_end:])[0]
    ok_from = k_end + (int(bad[-1]) + 1 if bad.size else 0)
    recovery_time = (ok_from - k_end) * Ts if ok_from < len(status) else None
    w0, w1 = t_end + SETTLE, t_end + SETTLE + WINDOW
    err, ref_err = _window_error(result, w0, w1), _window_error(clean, w0, w1)
    lsb = 2 * math.pi / 2 ** exp.noise.get("bits", 12) if exp.noise.get("kind") != "none" \
        else 1e-5
    limit = 2.0 * max(ref_err, FLOOR_LSB * lsb)
    lower, upper = model.bounds[:, 0], model.bounds[:, 1]
    margin = 0.0 if ep.controller == "ekf" else float(exp.params.get(
        "delta", 0.05 if ep.controller == "lee-khalil" else 0.1))
    th = result.theta_hat
    in_bounds = bool(np.all((th >= lower - margin - 1e-12) & (th <= upper + margin + 1e-12)))
    finite = bool(np.all(np.isfinite(result.torque)) and np.all(np.isfinite(th)))
    ok_in_time = recovery_time is not None and recovery_time <= OK_WITHIN + 1e-9
    recovered = bool(ok_in_time and err <= limit and in_bounds and finite
                     and not result.diverged and len(status) == int(round(exp.duration / Ts)))
    k_start = min(int(round(START / Ts)), len(result.q) - 1)
    rate = open_loop_rate(model, result.q[k_start], None if ep.joints == "all"
                          else [int(ep.joints)])
    amplification = math.exp(min(rate * ep.samples * Ts, 700.0))
    return {"robot": ep.robot, "controller": ep.controller, "fault": ep.fault,
            "samples": ep.samples, "joints": ep.joints, "integrator": ep.integrator,
            "recovered": recovered,
            "recovery_time": recovery_time, "error": err, "clean_error": ref_err,
            "error_limit": limit, "theta_in_bounds": in_bounds, "finite": finite,
            "diverged": bool(result.diverged), "open_loop_rate": rate,
            "blind_amplification": amplification,
            "within_horizon": amplification <= HORIZON_GAIN, "outliers": int(result.outliers),
            "recoveries": int(result.recoveries), "status_counts": status_counts(status)}


def campaign_episodes(robots=ROBOTS, controllers=CONTROLLERS, kinds=tuple(KINDS),
                      durations=DURATIONS, joints=("0", "all"), integrator="rk4"):
    return [Episode(r, c, k, d, j, integrator) for r in robots for c in controllers
            for k in kinds for d in durations for j in joints]


def _job(item):
    """One robot/controller: the clean twin, then its episodes (one process: shared build)."""
    (robot, controller, integrator), episodes, longest = item
    clean, exp, model = run_episode(Episode(robot, controller, "clean", 0,
                                            integrator=integrator), longest)
    rows = []
    for ep in episodes:
        result, _, _ = run_episode(ep, longest)
        rows.append(evaluate(ep, result, clean, exp, model))
    return rows


def run_campaign(episodes, workers=None, progress=True):
    """Every episode against its clean twin; rows in the episodes' order."""
    from pyadapt.studies.runner import pool_unordered

    longest = max(ep.samples for ep in episodes)
    groups: dict = {}
    for ep in episodes:
        groups.setdefault((ep.robot, ep.controller, ep.integrator), []).append(ep)
    items = [(key, eps, longest) for key, eps in groups.items()]
    workers = workers or 2
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(episodes), desc="fault episodes", unit="ep")
    rows = []
    for out in pool_unordered(_job, items, workers):
        rows += out
        if bar:
            bar.update(len(out))
    if bar:
        bar.close()
    order = {ep.id: i for i, ep in enumerate(episodes)}
    return sorted(rows, key=lambda r: order[Episode(r["robot"], r["controller"], r["fault"],
                                                      r["samples"], r["joints"],
                                                      r["integrator"]).id])


def format_table(rows) -> str:
    """One line per robot and controller: episodes, recovered, worst recovery time and error."""
    lines = [f"{'robot':9} {'controller':11} {'episodes':>8} {'recovered':>10} "
             f"{'max recovery s':>14} {'max err/limit':>13} {'outliers':>9} {'reinits':>8}"]
    keys = sorted({(r["robot"], r["controller"]) for r in rows},
                  key=lambda k: (ROBOTS.index(k[0]) if k[0] in ROBOTS else 99, k[1]))
    for robot, ctrl in keys:
        sel = [r for r in rows if r["robot"] == robot and r["controller"] == ctrl]
        rec = sum(r["recovered"] for r in sel)
        times = [r["recovery_time"] for r in sel if r["recovery_time"] is not None]
        ratio = max(r["error"] / r["error_limit"] for r in sel)
        lines.append(f"{robot:9} {ctrl:11} {len(sel):8d} {rec:5d} ({100 * rec / len(sel):3.0f}%)"
                     f" {max(times) if times else float('nan'):14.3f} {ratio:13.2f}"
                     f" {sum(r['outliers'] for r in sel):9d}"
                     f" {sum(r['recoveries'] for r in sel):8d}")
    failed = [r for r in rows if not r["recovered"]]
    total = len(rows)
    lines.append(f"total: {total - len(failed)} of {total} episodes recovered")
    for within, label in ((True, "within"), (False, "beyond")):
        sel = [r for r in rows if r["within_horizon"] == within]
        if sel:
            lines.append(f"  {label} the open-loop horizon (blind amplification exp(rate x "
                         f"fault length) {'<=' if within else '>'} {HORIZON_GAIN:g}): "
                         f"{sum(r['recovered'] for r in sel)} of {len(sel)} recovered")
    for r in failed[:20]:
        lines.append(f"  not recovered: {r['robot']} {r['controller']} {r['fault']} "
                     f"{r['samples']} samples joints={r['joints']}: recovery_time="
                     f"{r['recovery_time']}, error {r['error']:.3g} (limit "
                     f"{r['error_limit']:.3g}), bounds {r['theta_in_bounds']}, "
                     f"finite {r['finite']}")
    return "\n".join(lines)
