"""`pyadapt tune EXPERIMENT.toml`: Optuna search over the gains around a starting point.

Sampler: Optuna's TPE (multivariate, seeded), over multipliers of the experiment's gains in
log space (each in [1/range, range]); the first trial is the experiment's own gains (all
multipliers 1), so the reported factor is start / best. Trials are asked in fixed batches
(`batch`, independent of the cluster size, so the same seed gives the same trials on any
cluster), each trial's runs (trajectory amplitudes x seeds) go to the Dask runner
(`pyadapt.studies.runner`), and the results are told back in order.

Objective of a trial: the mean over its runs of

    rms_error / error_scale + hf_weight * hf_rel + saturation_weight * saturation
      + status_weight * status_rate                                   (a run that survives)
    divergence_penalty * (2 - t_div / duration)                       (a run that diverges)

with rms_error over the second half of the run (all joints), hf_rel the mean over joints of
the torque RMS above 10 Hz relative to the torque limit, saturation the fraction of samples
with a joint at its limit, status_rate the fraction of steps with an error status or the
EKF's covariance warning. Every weight is configurable in the file's `[tune]` table:

```toml
[tune]
trials = 40            # total, including the start (resuming adds up to this many)
batch = 4              # trials asked and run together
seed = 0               # sampler seed
range = 8.0            # each multiplier in [1/range, range]
knobs = ["bandwidth", "gamma"]   # subset of the controller's knobs (default: all)
amplitudes = [1.0, 0.6]          # trajectory amplitude scales
seeds = [1, 2]         # noise seeds; with sines, also the joints' frequencies (+-20 %)
duration = 10.0        # s per run (default: the experiment's)
error_scale = 1e-3     # rad
hf_weight = 10.0
saturation_weight = 10.0
status_weight = 100.0
divergence_penalty = 1000.0
plant = "model"        # or "lab-twin": each trial is one run of the Carleton lab twin's
                       # protocol (pyadapt.studies.lab) for `duration`; its error band takes the place
                       # of rms_error (amplitudes and seeds do not apply)
no_worse_than_start = ["hf_rel", "saturation"]   # optional: a trial worse than the start on
constraint_penalty = 1000.0      # these pays constraint_penalty x its relative excess
```

Knobs (multipliers): bandwidth (kp x^2, kv x; Craig's psi x), damping (kv), Lee-Khalil epsilon
(kept >= Ts), lambda0, gamma; Craig observer (K1 x, K2 x^2), psi (kept < kv: SPR); EKF Q1, R,
Q2, P0_theta (the parameter part of P0).

Outputs (the folder is reused to resume: `study.db` is the Optuna storage): `best.toml` (the
tuned experiment file), `best_config.h` (a C initialiser of the tuned config), `trials.csv`,
`summary.json`, `objective_history.png`, `pareto.png`.
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from pyadapt.studies.experiment import ExperimentError, load_experiment
from pyadapt.studies.runner import (Runner, check_c_experiment, experiment_to_dict, run_closed_loop,
                     study_settings)

KNOBS = {
    "lee-khalil": ("bandwidth", "damping", "epsilon", "lambda0", "gamma"),
    "craig": ("bandwidth", "observer", "psi", "gamma"),
    "ekf": ("bandwidth", "Q1", "R", "Q2", "P0_theta"),
}
DEFAULTS = {"trials": 40, "batch": 4, "seed": 0, "range": 8.0, "knobs": None,
            "amplitudes": [1.0, 0.6], "seeds": [1, 2], "duration": None,
            "error_scale": 1e-3, "hf_weight": 10.0, "saturation_weight": 10.0,
            "status_weight": 100.0, "divergence_penalty": 1000.0, "plant": "model",
            "no_worse_than_start": [], "constraint_penalty": 1000.0}
PLANTS = ("model", "lab-twin")
CONSTRAINABLE = {"hf_rel": 1e-6, "saturation": 1e-3}   # metric: floor of its relative excess


def _arr(v):
    return np.asarray(v, float)


def apply_knobs(exp_dict: dict, model, x: dict) -> dict:
    """The experiment with its gains multiplied by the knob values `x`."""
    p = dict(exp_dict["params"])
    n, Ts = model.n, exp_dict["Ts"]
    ctrl = exp_dict["controller"]
    from pyadapt.studies.experiment import CONTROLLERS
    cfg_default = CONTROLLERS[ctrl][1]()

    def get(key):   # the file's value or the config default; per-joint gains as arrays
        value = _arr(p.get(key, getattr(cfg_default, key)))
        return value * np.ones(n) if key in ("kp", "kv", "psi", "K1", "K2", "R", "Q1") else value

    out = {}
    f = x.get("bandwidth", 1.0)
    kp, kv = get("kp") * f ** 2, get("kv") * f * x.get("damping", 1.0)
    out.update(kp=kp, kv=kv)
    if ctrl == "lee-khalil":
        out["epsilon"] = max(float(get("epsilon")) * x.get("epsilon", 1.0), Ts)
        out["lambda0"] = float(get("lambda0")) * x.get("lambda0", 1.0)
        out["gamma"] = get("gamma") * x.get("gamma", 1.0)
    elif ctrl == "craig":
        psi = get("psi") * f * x.get("psi", 1.0)
        out["psi"] = np.minimum(psi, 0.9 * kv)          # SPR: 0 < psi < kv
        o = x.get("observer", 1.0)
        out["K1"], out["K2"] = get("K1") * o, get("K2") * o ** 2
        out["gamma"] = get("gamma") * x.get("gamma", 1.0)
    else:
        for key in ("Q1", "R", "Q2"):
            out[key] = get(key) * x.get(key, 1.0)
        if "P0_theta" in x:
            nx = 2 * n + model.p
            P0 = p.get("P0")
            P0 = np.array([1e-4] * (2 * n) + [1e-2] * model.p) if P0 is None else \
                np.broadcast_to(_arr(P0), (nx,)).copy()
            P0[2 * n:] *= x["P0_theta"]
            out["P0"] = P0
    for key, val in out.items():
        val = np.asarray(val, float)
        p[key] = float(val) if val.ndim == 0 else [float(v) for v in val]
    return {**exp_dict, "params": p}


def trial_runs(exp_dict: dict, settings: dict) -> list:
    """The runs of one trial: every amplitude scale x seed."""
    runs = []
    for amp in settings["amplitudes"]:
        for seed in settings["seeds"]:
            e = dict(exp_dict)
            traj = dict(e["trajectory"])
            if "amplitude" in traj or traj.get("kind") in ("square", "sines"):
                base = traj.get("amplitude", 1.0 if traj.get("kind") == "square" else 0.3)
                scaled = np.asarray(base, float) * amp
                traj["amplitude"] = float(scaled) if scaled.ndim == 0 else scaled.tolist()
            if traj.get("kind") == "sines":
                n = len(np.atleast_1d(traj["amplitude"]))
                omega = np.asarray(traj.get("omega", [0.5 + 0.15 * i for i in range(n)]), float)
                u = np.random.default_rng(seed).uniform(-1, 1, n)
                traj["omega"] = (omega * np.ones(n) * (1 + 0.2 * u)).tolist()
            e["trajectory"] = traj
            e["seed"] = int(seed)
            if settings.get("duration"):
                e["duration"] = float(settings["duration"])
            runs.append({"experiment": e})
    return runs


def run_cost(res: dict, s: dict) -> float:
    if res["diverged"] or not math.isfinite(res["rms_error"]):
        t = res["diverged_at"] or 0.0
        return s["divergence_penalty"] * (2.0 - t / res["duration"])
    return (res["rms_error"] / s["error_scale"] + s["hf_weight"] * res["hf_rel"]
            + s["saturation_weight"] * res["saturation"] + s["status_weight"] * res["status_rate"])


def summarize(results: list, s: dict) -> dict:
    costs = [run_cost(r, s) for r in results]
    ok = [r for r in results if not r["diverged"]]
    return {"objective": float(np.mean(costs)),
            "rms_error": float(np.mean([r["rms_error"] for r in ok])) if ok else math.inf,
            "hf_rel": float(np.mean([r["hf_rel"] for r in ok])) if ok else math.inf,
            "saturation": float(np.mean([r["saturation"] for r in results])),
            "status_events": int(sum(r["status_events"] for r in results)),
            "diverged": int(sum(r["diverged"] for r in results))}


def constrained(summ: dict, start: dict | None, s: dict) -> float:
    """The trial's objective plus constraint_penalty x its relative excess over the start
    trial in each `no_worse_than_start` metric (diverged trials are penalised already)."""
    obj = summ["objective"]
    if start is None or summ["diverged"]:
        return obj
    for key in s["no_worse_than_start"]:
        excess = (summ[key] - start[key]) / max(start[key], CONSTRAINABLE[key])
        obj += s["constraint_penalty"] * max(0.0, excess)
    return obj


def load_settings(path) -> dict:
    s = study_settings(path, "tune", DEFAULTS)
    for key in ("trials", "batch"):
        if isinstance(s[key], bool) or not isinstance(s[key], int) or s[key] < 1:
            raise ExperimentError(path, f"tune.{key}", "expected a positive integer")
    if isinstance(s["seed"], bool) or not isinstance(s["seed"], int) or s["seed"] < 0:
        raise ExperimentError(path, "tune.seed", "expected a non-negative integer")
    for key in ("range", "error_scale", "hf_weight", "saturation_weight", "status_weight",
                "divergence_penalty"):
        v = s[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ExperimentError(path, f"tune.{key}", f"expected a non-negative number, got {v!r}")
    if not s["range"] > 1 or not s["error_scale"] > 0:
        raise ExperimentError(path, "tune.range" if not s["range"] > 1 else "tune.error_scale",
                              "range must exceed 1 and error_scale must be positive")
    for key in ("amplitudes", "seeds"):
        v = s[key]
        if not isinstance(v, list) or not v or not all(
                isinstance(a, (int, float)) and not isinstance(a, bool) and a > 0 for a in v):
            raise ExperimentError(path, f"tune.{key}", "expected a non-empty list of positive numbers")
    if not all(isinstance(a, int) for a in s["seeds"]):
        raise ExperimentError(path, "tune.seeds", "expected integers")
    if s["plant"] not in PLANTS:
        raise ExperimentError(path, "tune.plant", f"expected one of {', '.join(PLANTS)}, got "
                              f"{s['plant']!r}")
    v = s["no_worse_than_start"]
    if not isinstance(v, list) or not all(isinstance(k, str) and k in CONSTRAINABLE for k in v):
        raise ExperimentError(path, "tune.no_worse_than_start", f"expected a list of "
                              f"{', '.join(CONSTRAINABLE)}, got {v!r}")
    c = s["constraint_penalty"]
    if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c < 0:
        raise ExperimentError(path, "tune.constraint_penalty", "expected a non-negative number")
    if s["duration"] is not None:
        v = s["duration"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise ExperimentError(path, "tune.duration", "expected a positive number of seconds")
    return s


def _knobs(path, exp, s):
    allowed = KNOBS[exp.controller]
    if s["knobs"] is None:
        return list(allowed)
    if not isinstance(s["knobs"], list) or not s["knobs"]:
        raise ExperimentError(path, "tune.knobs", "expected a non-empty list")
    bad = [k for k in s["knobs"] if k not in allowed]
    if bad:
        raise ExperimentError(path, "tune.knobs", f"unknown knob {bad[0]!r} for {exp.controller} "
                              f"(allowed: {', '.join(allowed)})")
    return list(s["knobs"])


def tune(path, out, scheduler=None, workers=2, trials=None, progress=True) -> dict:
    """Run (or resume) the study of an experiment file; returns the summary dict."""
    import optuna
    from optuna.distributions import FloatDistribution
    from optuna.trial import TrialState

    exp = load_experiment(path)
    check_c_experiment(exp)
    s = load_settings(path)
    if trials is not None:
        s["trials"] = trials
    knobs = _knobs(path, exp, s)
    model = exp.model()
    base = experiment_to_dict(exp)
    run_fn = run_closed_loop
    if s["plant"] == "lab-twin":
        if model.name != "carleton":
            raise ExperimentError(path, "tune.plant", f"the lab twin is the Carleton robot's; "
                                  f"this experiment's robot is {model.name!r}")
        from pyadapt.studies.labgains import run_twin
        run_fn = run_twin
        s = {**s, "amplitudes": [1.0], "seeds": [int(exp.seed)]}   # one fixed protocol run
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=s["seed"], multivariate=True,
                                         n_startup_trials=min(10, max(1, s["trials"] // 3)))
    study = optuna.create_study(study_name="tune", storage=f"sqlite:///{out / 'study.db'}",
                                direction="minimize", sampler=sampler, load_if_exists=True)
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(t.number, state=TrialState.FAIL)     # interrupted by a previous run
    dist = {k: FloatDistribution(1.0 / s["range"], s["range"], log=True) for k in knobs}
    if not study.trials:
        study.enqueue_trial({k: 1.0 for k in knobs})
    done = len([t for t in study.trials if t.state == TrialState.COMPLETE])
    bar = None
    n_runs = len(s["amplitudes"]) * len(s["seeds"])
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=(s["trials"] - done) * n_runs, desc="tune runs", unit="run")
    t0 = time.perf_counter()
    with Runner(scheduler, workers) as runner:
        while done < s["trials"]:
            batch = [study.ask(dist) for _ in range(min(s["batch"], s["trials"] - done))]
            runs, owners = [], []
            for tr in batch:
                e = apply_knobs(base, model, {k: tr.params[k] for k in knobs})
                for r in trial_runs(e, s):
                    runs.append(r)
                    owners.append(tr.number)
            results = runner.map(run_fn, runs, bar)
            summaries = {tr.number: summarize([r for r, o in zip(results, owners)
                                               if o == tr.number], s) for tr in batch}
            start = summaries.get(0, start_metrics(study))
            for tr in batch:
                summ = summaries[tr.number]
                for k, v in summ.items():
                    tr.set_user_attr(k, v)
                study.tell(tr, constrained(summ, start, s))
            done += len(batch)
        n_workers = runner.n_workers
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    return write_outputs(out, path, exp, base, model, study, knobs, s, wall, n_workers)


def start_metrics(study) -> dict | None:
    """The start trial's (number 0) metrics, once it is complete (resumed studies)."""
    from optuna.trial import TrialState

    done = [t for t in study.trials if t.number == 0 and t.state == TrialState.COMPLETE]
    return dict(done[0].user_attrs) if done else None


def write_outputs(out, path, exp, base, model, study, knobs, s, wall, n_workers):
    from optuna.trial import TrialState

    from pyadapt.studies.gains import dump_toml

    trials = [t for t in study.trials if t.state == TrialState.COMPLETE]
    trials.sort(key=lambda t: t.number)
    with open(out / "trials.csv", "w", newline="") as fh:
        cols = ["number", "objective", *knobs, "rms_error", "hf_rel", "saturation",
                "status_events", "diverged"]
        w = csv.writer(fh)
        w.writerow(cols)
        for t in trials:
            w.writerow([t.number, t.value, *(t.params.get(k) for k in knobs),
                        *(t.user_attrs.get(k) for k in cols[2 + len(knobs):])])
    start = trials[0]
    best = min(trials, key=lambda t: t.value)
    tuned = apply_knobs(base, model, {k: best.params[k] for k in knobs})
    tuned_file = {k: v for k, v in tuned.items() if k != "robot"}
    robot = base["robot"]
    from pyadapt.studies.gains import robot_reference
    tuned_file = {"description": f"tuned by pyadapt tune from {Path(path).name} "
                                 f"(objective {best.value:.4g}, start {start.value:.4g})",
                  "robot": robot_reference(robot, out / "best.toml"),
                  **{k: v for k, v in tuned_file.items() if k != "description"}}
    (out / "best.toml").write_text(dump_toml(tuned_file))
    (out / "best_config.h").write_text(c_initialiser(tuned, exp.controller))
    summary = {"experiment": str(path), "controller": exp.controller, "robot": model.name,
               "sampler": "optuna TPESampler(multivariate=True)", "seed": s["seed"],
               "knobs": knobs, "trials": len(trials), "start_objective": start.value,
               "best_objective": best.value, "best_trial": best.number,
               "factor": start.value / best.value if best.value > 0 else math.inf,
               "best_multipliers": best.params, "best_metrics": best.user_attrs,
               "start_metrics": start.user_attrs, "wall_seconds": wall, "workers": n_workers,
               "settings": s}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    figures(out, trials)
    return summary


def c_initialiser(exp_dict: dict, controller: str) -> str:
    """A C function setting every field of the tuned config (the generated struct's fields,
    read back from the cffi struct `pyadapt.native.bindings` would pass to *_init)."""
    from pyadapt.native.bindings import _c_config, load_model_lib
    from pyadapt.studies.runner import experiment_from_dict

    exp = experiment_from_dict(exp_dict)
    model = exp.model()
    ctl = exp.make_controller(model)
    ffi, _ = load_model_lib(model.name)
    kind, cfg = _c_config(ffi, model.name, ctl, exp.Ts, model.torque_limit)
    nm, N = model.name, model.name.upper()
    lines = [f"/* Tuned configuration of {nm}'s {controller} controller (pyadapt tune). */",
             f'#include "{nm}_control.h"', "#include <string.h>", "",
             f"static void {nm}_{kind}_tuned_config({nm}_{kind}_config *cfg)", "{"]
    body = ["    memset(cfg, 0, sizeof *cfg);"]
    for name, fld in ffi.typeof(cfg[0]).fields:
        val = getattr(cfg, name)
        if fld.type.kind == "array":
            vals = ", ".join(f"{N}_R({float(v)!r})" for v in val)
            lines.append(f"    static const {nm}_real {name}[{len(val)}] = {{{vals}}};")
            body.append(f"    memcpy(cfg->{name}, {name}, sizeof {name});")
        elif fld.type.cname == "int":
            body.append(f"    cfg->{name} = {int(val)};")
        else:
            body.append(f"    cfg->{name} = {N}_R({float(val)!r});")
    return "\n".join(lines + body + ["}", ""])


def pareto_front(points):
    """Indices of the points (x, y) not dominated in both (smaller is better), by x."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best_y = [], math.inf
    for i in order:
        if points[i][1] < best_y:
            front.append(i)
            best_y = points[i][1]
    return front


def figures(out, trials):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nums = [t.number for t in trials]
    vals = np.array([t.value for t in trials])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy(nums, vals, "o", ms=3, label="trial")
    ax.semilogy(nums, np.minimum.accumulate(vals), "-", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "objective_history.png", dpi=120)
    plt.close(fig)
    pts = [(t.user_attrs.get("hf_rel", math.inf), t.user_attrs.get("rms_error", math.inf))
           for t in trials]
    ok = [i for i, p in enumerate(pts) if all(math.isfinite(v) for v in p)]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if ok:
        sub = [pts[i] for i in ok]
        ax.loglog([p[0] for p in sub], [p[1] for p in sub], "o", ms=3, label="trial (no divergence)")
        front = [sub[i] for i in pareto_front(sub)]
        ax.loglog([p[0] for p in front], [p[1] for p in front], "r-o", ms=4, label="Pareto front")
    ax.set_xlabel("torque HF RMS / torque limit (mean over joints)")
    ax.set_ylabel("rms tracking error, 2nd half")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "pareto.png", dpi=120)
    plt.close(fig)


SINGLE_THREADED = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


class _Processes:
    """The same runs on a plain pool of worker processes, no Dask: the machine's own scaling
    for this workload, the ceiling the Dask runner is compared with."""

    def __init__(self, workers: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        self.n_workers = workers
        # one BLAS/OpenMP thread per process, as Dask's nanny gives its workers
        # (distributed.nanny.pre-spawn-environ): two processes with a pool of threads each
        # oversubscribe the cores (measured: 0.12 s runs took 0.19 s two at a time)
        # (set while the pool lives: its processes start on demand)
        self._saved = {k: os.environ.get(k) for k in SINGLE_THREADED}
        os.environ.update(SINGLE_THREADED)
        self.pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))

    def map(self, fn, items):
        return list(self.pool.map(fn, items))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.pool.shutdown()
        for k, v in self._saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def throughput(path, runs_per_worker=32, workers_list=(1, 2), repeats=3) -> list:
    """Trials per second with each worker count in one process (the same trials each time:
    the experiment's start gains, `runs_per_worker * max(workers_list)` runs: 64 by default,
    long enough that the batch's last straggler and the task start-up do not dominate), on the
    Dask runner and, as the machine's ceiling for this workload, on a plain process pool.
    Runners and worker counts alternate `repeats` times, so a burst of load elsewhere on the
    machine hits one repetition, not one configuration; one row per (repetition, runner,
    worker count)."""
    exp = load_experiment(path)
    check_c_experiment(exp)
    s = load_settings(path)
    base = experiment_to_dict(exp)
    per_trial = trial_runs(base, s)
    n_trials = max(1, runs_per_worker * max(workers_list) // len(per_trial))
    runs = per_trial * n_trials
    rows = []
    for rep in range(repeats):
        for name, make in (("dask", lambda w: Runner(None, w)), ("processes", _Processes)):
            for w in workers_list:
                with make(w) as runner:
                    runner.map(run_closed_loop, per_trial[:1] * runner.n_workers)   # build, warm up
                    t0 = time.perf_counter()
                    results = runner.map(run_closed_loop, runs)
                    wall = time.perf_counter() - t0
                rows.append({"repeat": rep, "runner": name, "workers": w, "trials": n_trials,
                             "runs": len(runs), "seconds": wall,
                             "trials_per_second": n_trials / wall,
                             "objective": summarize(results[:len(per_trial)], s)["objective"]})
    return rows


def speedups(rows, runner="dask") -> list:
    """Per repetition of `throughput`: trials/s with the most workers over trials/s with one."""
    out = []
    for rep in sorted({r["repeat"] for r in rows}):
        rs = sorted((r for r in rows if r["repeat"] == rep and r["runner"] == runner),
                    key=lambda r: r["workers"])
        if len(rs) > 1:
            out.append(rs[-1]["trials_per_second"] / rs[0]["trials_per_second"])
    return out
