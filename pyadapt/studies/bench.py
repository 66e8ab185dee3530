"""`pyadapt bench`: step times of the generated C controllers and closed-loop speed C vs Python.

Step times: for each robot, controller and real type, the C closed loop runs `steps` samples
(12-bit quantised positions) and the recorded inputs are replayed through the controller's
step with every call timed by CLOCK_MONOTONIC (pa_bench_impl.h); median, p99 and max are
reported, with the timer's own overhead. Closed loop: a 100 s simulation in C (the
`*_simulate` call, plant RK4 included) and in the Python reference, same settings.
The machines are noisy: compare ratios measured in one run.
"""
from __future__ import annotations

import json
import time

import numpy as np

from pyadapt.controllers.base import INTEGRATORS
from pyadapt.controllers.craig import Craig, CraigConfig
from pyadapt.controllers.ekf import EKF, EKFConfig
from pyadapt.controllers.lee_khalil import LeeKhalil, LeeKhalilConfig
from pyadapt.sim.measurement import PositionSensor
from pyadapt.model import load_robot
from pyadapt.paths import REPO_ROOT
from pyadapt.trajectories import SquareWave, Warshaw

ROBOTS = ("planar2", "carleton")
CONTROLLERS = ("lee-khalil", "craig", "ekf")


def paper_setup(robot: str, controller: str):
    """(model, controller instance, trajectory, Ts) with the paper's settings for the robot:
    planar2 = the simulation study (Sec. 3.1, 4.1, 5.1), carleton = the experiments (3.2-5.2)."""
    model = load_robot(robot)
    if robot == "carleton":
        Ts, traj, g = 2e-3, Warshaw(), dict(kp=36.0, kv=12.0)
        make = {"lee-khalil": lambda: LeeKhalil(model, LeeKhalilConfig(
                    gamma=0.3, epsilon=0.01, saturation=8.5, **g)),
                "craig": lambda: Craig(model, CraigConfig(gamma=0.1, K2=500.0, **g)),
                "ekf": lambda: EKF(model, EKFConfig(R=2e-4, Q1=0.8, Q2=1e-3,
                                                    P0=[0.1] * (2 * model.n + model.p), Ts=Ts,
                                                    **g))}
    else:
        Ts, traj = 1e-3, SquareWave(model.n)
        make = {"lee-khalil": lambda: LeeKhalil(model, LeeKhalilConfig()),
                "craig": lambda: Craig(model, CraigConfig()),
                "ekf": lambda: EKF(model, EKFConfig())}
    return model, make[controller](), traj, Ts


def with_config(setup, **changes):
    """`setup` (paper_setup, any_setup, ...) whose controller config has `changes` (e.g.
    integrator="discrete", pd_check_every=10; fields the config lacks are left alone)."""
    import dataclasses

    def make(robot, controller):
        model, ctrl, traj, Ts = setup(robot, controller)
        fields = {k: v for k, v in changes.items() if getattr(ctrl.cfg, k, v) != v}
        if fields:
            ctrl = type(ctrl)(model, dataclasses.replace(ctrl.cfg, **fields), theta0=ctrl.theta0)
        return model, ctrl, traj, Ts
    return make


def _stats(ns):
    return {"median_ns": float(np.median(ns)), "p99_ns": float(np.percentile(ns, 99)),
            "max_ns": float(ns.max()), "samples": int(ns.size)}


def step_times(robot, controller, real="double", steps=1_000_000, setup=None, bits=12,
               integrator="rk4", extra_cflags=(), pd_check_every=0, generated=None):
    """Per-step C times, replaying the controller's own closed loop (`setup`: paper_setup or
    experiment_setup; positions quantised to `bits`; pd_check_every: the EKF's; generated:
    another folder of generated code for the robot, e.g. one kernel in another form)."""
    from pyadapt.controllers.base import Reference
    from pyadapt.native.bindings import NativeController, build_label

    model, ctrl, traj, Ts = with_config(setup or paper_setup, integrator=integrator,
                                        pd_check_every=pd_check_every)(robot, controller)
    t = np.arange(steps + 1) * Ts
    rq, rqd, rqdd = traj.evaluate(t)
    ref = np.concatenate([rq, rqd, rqdd], axis=1)
    lsb = PositionSensor("quantize", bits=bits).lsb
    native = NativeController(model, ctrl, Ts, real, extra_cflags, generated)
    native.reset(rq[0], Reference(rq[0], rqd[0], rqdd[0]))
    done, q, _, _, _, _ = native.simulate(model.theta_true, ref, None, lsb, rq[0], steps, 1,
                                          10.0, log_state=False)
    y = lsb * np.round(q / lsb)
    native.reset(rq[0], Reference(rq[0], rqd[0], rqdd[0]))
    ns = native.bench(y, ref[:done])
    out = {"robot": robot, "controller": controller, "real": real, "integrator": integrator,
           "build": build_label(extra_cflags), **_stats(ns),
           "pd_check_every": getattr(ctrl.cfg, "pd_check_every", None),
           "timer_overhead_median_ns": float(np.median(native.timer_overhead()))}
    return out


def closed_loop_times(robot, controller, seconds=100.0, python_seconds=100.0, setup=None):
    from pyadapt.sim.simulate import SimConfig, simulate

    model, ctrl, traj, Ts = (setup or paper_setup)(robot, controller)
    sensor = PositionSensor("quantize")
    t0 = time.perf_counter()
    simulate(model, ctrl, traj, sensor, SimConfig(Ts=Ts, duration=seconds), backend="c")
    c_total = time.perf_counter() - t0
    # the C call alone (reference and logs prepared outside)
    from pyadapt.controllers.base import Reference
    from pyadapt.native.bindings import NativeController
    steps = int(round(seconds / Ts))
    tt = np.arange(steps + 1) * Ts
    rq, rqd, rqdd = traj.evaluate(tt)
    ref = np.concatenate([rq, rqd, rqdd], axis=1)
    native = NativeController(model, ctrl, Ts)
    native.reset(rq[0], Reference(rq[0], rqd[0], rqdd[0]))
    t0 = time.perf_counter()
    native.simulate(model.theta_true, ref, None, sensor.lsb, rq[0], steps, 1, 10.0,
                    log_state=False)
    c_call = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate(model, ctrl, traj, sensor, SimConfig(Ts=Ts, duration=python_seconds))
    py = (time.perf_counter() - t0) * seconds / python_seconds
    return {"robot": robot, "controller": controller, "simulated_s": seconds,
            "seconds_c": c_call, "seconds_c_end_to_end": c_total, "seconds_python": py,
            "python_simulated_s": python_seconds, "ratio": py / c_call}


def any_setup(robot: str, controller: str):
    """(model, controller, trajectory, Ts) for any robot -- a bundled name or a spec path: the
    paper's gains for planar2 and carleton, else the bundled experiments/<robot>_<ctrl>.toml
    where there is one, else the robot's model-based starting gains (`pyadapt gains`) on its
    default trajectory."""
    from pyadapt.paths import REPO_ROOT
    from pyadapt.trajectories import make_trajectory

    if robot in ROBOTS:
        return paper_setup(robot, controller)
    if (REPO_ROOT / "experiments" / f"{robot}_{controller.replace('-', '_')}.toml").is_file():
        return experiment_setup(robot, controller)
    from pyadapt.studies.gains import gains_experiment

    exp = gains_experiment(robot, controller)
    model = exp.model()
    return model, exp.make_controller(model), make_trajectory(exp.trajectory, model.n), exp.Ts


def run_bench(steps=1_000_000, python_seconds=100.0, robots=ROBOTS, reals=("double", "float"),
              progress=True, march=None):
    """Step times (both integrators, both real types; with `march` also the -march=<march>
    build, in the same run), closed loop C vs Python, discrete vs RK4 accuracy, op counts."""
    from pyadapt.native.bindings import generated_for, march_flags

    builds = [()] + ([march_flags(march)] if march else [])
    models = {r: any_setup(r, CONTROLLERS[0])[0] for r in robots}   # bad input fails first
    jobs = [(r, c, real, i, b) for r in robots for c in CONTROLLERS for i in INTEGRATORS
            for real in reals for b in builds]
    result = {"steps": [], "closed_loop": [], "integrator_accuracy": [], "ops": {}}
    for robot, ctrl, real, integ, build in _progress(jobs, progress, "step times"):
        result["steps"].append(step_times(robot, ctrl, real, steps, setup=any_setup,
                                          integrator=integ, extra_cflags=build))
    for robot, ctrl in _progress([(r, c) for r in robots for c in CONTROLLERS], progress,
                                 "discrete vs rk4"):
        result["integrator_accuracy"].append(integrator_accuracy(robot, ctrl, setup=any_setup))
    for robot, ctrl in _progress([(r, c) for r in robots for c in CONTROLLERS], progress,
                                 "closed loop"):
        result["closed_loop"].append(closed_loop_times(robot, ctrl, 100.0, python_seconds,
                                                       setup=any_setup))
    for robot, model in models.items():
        result["ops"][robot] = json.loads(
            (generated_for(model) / model.name / "model.json").read_text())["ops"]
    return result


def integrator_accuracy(robot, controller, seconds=None, setup=None):
    """The discrete form against the default RK4 on the same noise-free C closed loop (so the
    differences are the discretisation's alone): each one's peak tracking error, the RMS torque
    difference relative to the RK4 run's RMS torque, and the final parameter estimates' largest
    relative difference (base parameters a run does not excite may wander apart in either).
    `seconds`: the paper's run length for planar2 (100 s), else 30 s."""
    from pyadapt.sim.simulate import SimConfig, simulate

    seconds = seconds or (100.0 if robot == "planar2" else 30.0)
    runs = {}
    for integ in INTEGRATORS:
        model, ctrl, traj, Ts = with_config(setup or paper_setup, integrator=integ)(robot,
                                                                                   controller)
        runs[integ] = simulate(model, ctrl, traj, PositionSensor("none"),
                               SimConfig(Ts=Ts, duration=seconds), backend="c")
    a, b = runs["rk4"], runs["discrete"]
    out = {"robot": robot, "controller": controller, "seconds": seconds,
           "diverged": {"rk4": a.diverged, "discrete": b.diverged}}
    if a.diverged or b.diverged:
        return out
    th = np.abs(a.theta_hat[-1])
    out.update(peak_error_rk4=np.abs(a.error).max(axis=0).tolist(),
               peak_error_discrete=np.abs(b.error).max(axis=0).tolist(),
               torque_diff_rms_rel=float(np.sqrt(np.mean((b.torque - a.torque) ** 2))
                                         / np.sqrt(np.mean(a.torque ** 2))),
               theta_diff_rel=float((np.abs(b.theta_hat[-1] - a.theta_hat[-1])
                                     / np.maximum(th, 1e-12)).max()))
    return out


def _progress(items, enabled, desc):
    if not enabled:
        return items
    from tqdm import tqdm
    return tqdm(items, desc=desc, leave=False)


def format_table(result) -> str:
    lines = ["| robot | controller | integrator | real | build | median ns | p99 ns | max ns | "
             "max/median |", "|---|---|---|---|---|---:|---:|---:|---:|"]
    for s in result["steps"]:
        lines.append(f"| {s['robot']} | {s['controller']} | {s.get('integrator', 'rk4')} | "
                     f"{s['real']} | {s.get('build', '')} | {s['median_ns']:.0f} | "
                     f"{s['p99_ns']:.0f} | {s['max_ns']:.0f} | "
                     f"{s['max_ns'] / s['median_ns']:.1f} |")
    overhead = np.median([s["timer_overhead_median_ns"] for s in result["steps"]])
    lines += ["", f"(timer overhead, included above: median {overhead:.0f} ns per step)", "",
              "| robot | controller | 100 s in C (s) | in Python (s) | ratio |",
              "|---|---|---:|---:|---:|"]
    for c in result["closed_loop"]:
        note = "" if c["python_simulated_s"] == c["simulated_s"] else \
            f" (from {c['python_simulated_s']:g} s)"
        lines.append(f"| {c['robot']} | {c['controller']} | {c['seconds_c']:.4f} | "
                     f"{c['seconds_python']:.1f}{note} | {c['ratio']:.0f}x |")
    if result.get("integrator_accuracy"):
        lines += ["", "discrete vs rk4 (same noise-free C closed loop):", "",
                  "| robot | controller | s | peak error rk4 | peak error discrete | "
                  "RMS torque diff / RMS torque | final theta diff (rel) |",
                  "|---|---|---:|---|---|---:|---:|"]
        for a in result["integrator_accuracy"]:
            if "torque_diff_rms_rel" not in a:
                lines.append(f"| {a['robot']} | {a['controller']} | {a['seconds']:g} | "
                             f"diverged: {a['diverged']} | | | |")
                continue
            fmt = lambda v: ", ".join(f"{x:.3g}" for x in v)  # noqa: E731
            lines.append(f"| {a['robot']} | {a['controller']} | {a['seconds']:g} | "
                         f"{fmt(a['peak_error_rk4'])} | {fmt(a['peak_error_discrete'])} | "
                         f"{a['torque_diff_rms_rel']:.2g} | {a['theta_diff_rel']:.2g} |")
    return "\n".join(lines)


def dumps(result) -> str:
    return json.dumps(result, indent=2)


def float_study(epsilons=(1e-3, 5e-4, 4e-4, 3e-4), seconds=20.0, Ts=1e-3):
    """Lee-Khalil on planar2 with 12-bit quantised positions: float vs double build of the C
    step at several eps (the observer gain 1/eps^2 magnifies rounding). Torque deviation over
    the first 2 s relative to each joint's peak torque, and the peak-error change."""
    from pyadapt.sim.simulate import SimConfig, simulate

    model = load_robot("planar2")
    rows = []
    for eps in epsilons:
        runs = {}
        for real in ("double", "float"):
            runs[real] = simulate(model, LeeKhalil(model, LeeKhalilConfig(epsilon=eps)),
                                  SquareWave(model.n), PositionSensor("quantize"),
                                  SimConfig(Ts=Ts, duration=seconds), backend="c", real=real)
        d, f = runs["double"], runs["float"]
        k = min(int(round(2.0 / Ts)), len(d.t), len(f.t))
        row = {"epsilon": eps, "Ts": Ts, "double_diverged": d.diverged,
               "float_diverged": f.diverged}
        if not (d.diverged or f.diverged):
            row["torque_dev_rel"] = (np.abs(f.torque[:k] - d.torque[:k]).max(axis=0)
                                     / np.abs(d.torque[:k]).max(axis=0)).tolist()
            row["peak_error_change_rel"] = (np.abs(f.error).max(axis=0)
                                            / np.abs(d.error).max(axis=0) - 1).tolist()
        rows.append(row)
    return rows


# --- serial robots (UR5, Panda): the targets of the serial-robot issue ------------------------
SERIAL_ROBOTS = ("ur5", "panda")
PD_CHECK = 10   # the serial bench's EKF rows with pd_check_every = 10
SERIAL_TARGETS = {"panda_build_s": 60.0, "panda_ekf_step_us": 100.0, "ur5_id_flops": 500}


def experiment_setup(robot: str, controller: str):
    """(model, controller, trajectory, Ts) of experiments/<robot>_<controller>.toml."""
    from pyadapt.studies.experiment import load_experiment
    from pyadapt.paths import REPO_ROOT
    from pyadapt.trajectories import make_trajectory

    exp = load_experiment(REPO_ROOT / "experiments" / f"{robot}_{controller.replace('-', '_')}.toml")
    model = exp.model()
    return model, exp.make_controller(model), make_trajectory(exp.trajectory, model.n), exp.Ts


def build_times(robot="panda", repeats=3):
    """Wall time of `modelgen build` for one spec (load + base parameters + derivation + C for
    the model and the three controllers + atomic write), in a fresh process each time so no
    cache helps; median and spread over `repeats`."""
    import subprocess
    import sys
    import tempfile

    from pyadapt.model import ROBOTS_DIR

    code = ("import time, sys; t0 = time.perf_counter(); from modelgen.cli import main; "
            "rc = main(['build', sys.argv[1], '--out', sys.argv[2]]); "
            "print(time.perf_counter() - t0); sys.exit(rc)")
    seconds = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as out:
            run = subprocess.run([sys.executable, "-c", code, str(ROBOTS_DIR / f"{robot}.toml"),
                                  out], capture_output=True, text=True, check=True)
            seconds.append(float(run.stdout.strip().splitlines()[-1]))
    return {"robot": robot, "median_s": float(np.median(seconds)), "min_s": min(seconds),
            "max_s": max(seconds), "repeats": repeats}


def inverse_dynamics_comparison(robot="ur5", calls=200_000, repeats=7):
    """Generated inverse dynamics (numeric parameters) vs Pinocchio's rnea on the same URDF.

    Both are timed from Python per call over the same random states; each one's per-call
    overhead is measured separately and stated: for the generated C a cffi call of a no-op C
    function with the same four array arguments, for Pinocchio rnea on an empty model (the
    boost.python argument conversion). The C kernel is also timed in a C loop."""
    import timeit

    from pyadapt.native.bindings import GENERATED, load_model_lib

    try:
        import pinocchio as pin
    except ImportError:
        return {"robot": robot, "skipped": "Pinocchio (pip package `pin`) is not installed"}
    model = load_robot(robot)
    ffi, lib = load_model_lib(robot)
    from pyadapt.native.pinbench import pinocchio_model
    pmodel = pinocchio_model(robot)   # the spec's URDF, gravity and locks
    pdata = pmodel.createData()
    empty = pin.Model()
    edata = empty.createData()
    z0 = np.zeros(0)
    rng = np.random.default_rng(0)
    count = 1000
    Q, V, A = (rng.uniform(-1, 1, (count, model.n)) for _ in range(3))
    q, v, a = Q[0].copy(), V[0].copy(), A[0].copy()
    tau = np.zeros(model.n)
    ptr = lambda x: ffi.cast("double *", ffi.from_buffer(x))  # noqa: E731
    pq, pv, pa, pt = ptr(q), ptr(v), ptr(a), ptr(tau)
    ours_fn = getattr(lib, f"{robot}_inverse_dynamics")
    noop_fn = getattr(lib, f"{robot}_noop_kernel")
    n_call = calls // 10

    def per_call(stmt):
        return min(timeit.repeat(stmt, number=n_call, repeat=repeats)) / n_call * 1e9

    ours = per_call(lambda: ours_fn(pq, pv, pa, pt))
    ours_overhead = per_call(lambda: noop_fn(pq, pv, pa, pt))
    theirs = per_call(lambda: pin.rnea(pmodel, pdata, q, v, a))
    theirs_overhead = per_call(lambda: pin.rnea(empty, edata, z0, z0, z0))
    chk = ffi.new("double *")
    bufs = [np.ascontiguousarray(x.ravel()) for x in (Q, V, A)]
    in_c = min(getattr(lib, f"{robot}_inverse_dynamics_bench")(
        calls, count, *(ptr(b) for b in bufs), chk) for _ in range(repeats)) / calls
    ops = json.loads((GENERATED / robot / "model.json").read_text())["ops"]["inverse_dynamics"]
    # same numbers? (the comparison is only meaningful if both compute the same thing)
    ours_fn(pq, pv, pa, pt)
    agree = float(np.abs(tau - pin.rnea(pmodel, pdata, q, v, a)).max())
    return {"robot": robot, "flops": ops, "generated_ns": ours, "generated_overhead_ns":
            ours_overhead, "pinocchio_ns": theirs, "pinocchio_overhead_ns": theirs_overhead,
            "generated_net_ns": ours - ours_overhead, "pinocchio_net_ns": theirs - theirs_overhead,
            "generated_in_c_loop_ns": in_c, "max_abs_difference": agree}


def run_serial_bench(steps=20_000, build_repeats=3, progress=True, march=None):
    from pyadapt.native.bindings import march_flags

    builds = [()] + ([march_flags(march)] if march else [])
    out = {"build": build_times("panda", build_repeats), "steps": []}
    # the EKF also with P's full PD check every PD_CHECK samples (pd_check_every)
    jobs = [(r, c, i, b, pd) for r in SERIAL_ROBOTS for c in CONTROLLERS for i in INTEGRATORS
            for b in builds for pd in ((0, PD_CHECK) if c == "ekf" else (0,))]
    for robot, ctrl, integ, build, pd in _progress(jobs, progress, "serial step times"):
        out["steps"].append(step_times(robot, ctrl, "double", steps, setup=experiment_setup,
                                       bits=18, integrator=integ, extra_cflags=build,
                                       pd_check_every=pd))
    out["inverse_dynamics"] = inverse_dynamics_comparison("ur5")
    out["targets"] = dict(SERIAL_TARGETS)
    return out


def format_serial_table(result) -> str:
    b = result["build"]
    t = result["targets"]
    lines = [f"modelgen build panda (base parameters, model + 3 controllers): median "
             f"{b['median_s']:.2f} s (min {b['min_s']:.2f}, max {b['max_s']:.2f}, "
             f"{b['repeats']} runs; target <= {t['panda_build_s']:g} s)", "",
             "| robot | controller | integrator | build | PD check of P | median us | p99 us | "
             "max us |",
             "|---|---|---|---|---|---:|---:|---:|"]
    for s in result["steps"]:
        every = s.get("pd_check_every")
        check = "" if every is None else ("every sample" if every <= 1 else f"every {every}")
        lines.append(f"| {s['robot']} | {s['controller']} | {s.get('integrator', 'rk4')} | "
                     f"{s.get('build', '')} | {check} | {s['median_ns'] / 1e3:.1f} | "
                     f"{s['p99_ns'] / 1e3:.1f} | {s['max_ns'] / 1e3:.1f} |")
    lines.append(f"(target: panda ekf median <= {t['panda_ekf_step_us']:g} us)")
    d = result["inverse_dynamics"]
    if "skipped" in d:
        lines += ["", f"inverse dynamics comparison skipped: {d['skipped']}"]
    else:
        lines += ["", f"{d['robot']} inverse dynamics, numeric parameters: {d['flops']} flops "
                  f"(target <= {t['ur5_id_flops']})",
                  "| per call from Python | generated C (cffi) | Pinocchio rnea |",
                  "|---|---:|---:|",
                  f"| raw | {d['generated_ns']:.0f} ns | {d['pinocchio_ns']:.0f} ns |",
                  f"| call overhead (no-op / empty model) | {d['generated_overhead_ns']:.0f} ns | "
                  f"{d['pinocchio_overhead_ns']:.0f} ns |",
                  f"| net | {d['generated_net_ns']:.0f} ns | {d['pinocchio_net_ns']:.0f} ns |",
                  f"generated kernel in a C loop: {d['generated_in_c_loop_ns']:.0f} ns per call; "
                  f"max |tau difference| {d['max_abs_difference']:.1e}"]
    return "\n".join(lines)


# --- the looped per-link form (modelgen/looped.py) against the straight-line one ----------
# the bundled serial robots, and two larger test arms of the checkout (8 and 12 joints)
FORM_ROBOTS = ("arm3", "scara4", "so101", "ur5", "panda",
               *(str(REPO_ROOT / "tests" / "fixtures" / f"chain{n}.toml") for n in (8, 12)))
FORM_STEPS = {"products_dynamics": "lee-khalil"}   # the step that calls each looped kernel


def run_forms_bench(robots=FORM_ROBOTS, steps=20_000, repeats=3, progress=True):
    """Per robot and looped kernel: both forms' operation counts, the form the rule picks, and
    the median step time of the controller that calls the kernel with each form (both
    integrators; the median of `repeats` alternating runs, each the median over `steps`)."""
    from modelgen import looped
    from pyadapt.native.bindings import generated_for

    rows = []
    jobs = [(r, k) for r in robots for k in looped.LOOPED]
    for robot, kernel in _progress(jobs, progress, "forms"):
        model = any_setup(robot, FORM_STEPS[kernel])[0]
        if getattr(model.spec, "chain", None) is None:
            rows.append({"robot": robot, "kernel": kernel,
                         "skipped": "not a serial chain: no looped form"})
            continue
        folders = {form: generated_for(model, {kernel: form == "looped"})
                   for form in ("straight", "looped")}
        meta = json.loads((folders["straight"] / model.name / "model.json").read_text())
        ops = meta["forms"][kernel]["ops"]
        row = {"robot": model.name, "kernel": kernel, "controller": FORM_STEPS[kernel],
               "straight_ops": min(v for f, v in ops.items() if f != "looped"),
               "looped_ops": ops["looped"]}
        row["rule"] = "looped" if looped.choose(kernel, row["straight_ops"]) else "straight"
        for integ in INTEGRATORS:
            runs = {form: [] for form in folders}
            for _ in range(repeats):
                for form, folder in folders.items():
                    runs[form].append(step_times(robot, FORM_STEPS[kernel], "double", steps,
                                                 setup=any_setup, bits=18, integrator=integ,
                                                 generated=folder)["median_ns"])
            for form in folders:
                row[f"{integ}_{form}_ns"] = float(np.median(runs[form]))
        rows.append(row)
    return {"forms": rows, "steps": steps, "repeats": repeats}


def format_forms_table(result) -> str:
    lines = ["| robot | kernel (step) | straight ops | looped ops | rule | "
             + " | ".join(f"{i} straight / looped ns (ratio)" for i in INTEGRATORS) + " |",
             "|---|---|---:|---:|---|" + "---:|" * len(INTEGRATORS)]
    for r in result["forms"]:
        if "skipped" in r:
            lines.append(f"| {r['robot']} | {r['kernel']} | {r['skipped']} |")
            continue
        cells = [f"{r[f'{i}_straight_ns']:.0f} / {r[f'{i}_looped_ns']:.0f} "
                 f"({r[f'{i}_looped_ns'] / r[f'{i}_straight_ns']:.2f})" for i in INTEGRATORS]
        lines.append(f"| {r['robot']} | {r['kernel']} ({r['controller']}) | {r['straight_ops']} | "
                     f"{r['looped_ops']} | {r['rule']} | " + " | ".join(cells) + " |")
    lines.append(f"(median step time: {result['repeats']} alternating runs of {result['steps']} "
                 "steps each, 18-bit positions; ratio < 1: the looped form is faster)")
    return "\n".join(lines)
