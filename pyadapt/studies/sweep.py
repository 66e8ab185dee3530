"""`pyadapt sweep EXPERIMENT.toml`: Monte Carlo robustness of one configuration.

Factors (the file's `[sweep]` table; each a list of levels):

```toml
[sweep]
design = "grid"                  # every combination, or "random": `samples` draws
samples = 40                     # random design only
seed = 0                         # random design: the draws; also the initial-error signs
initial_error = [0.0, 0.3, 0.6]  # theta0_i = theta_i (1 + e s_i), s_i = +-1 seeded per run
encoder_bits = [12, 16, 18]      # quantised positions at that resolution
amplitude = [0.5, 1.0, 1.5]      # trajectory amplitude scale
seeds = [1, 2, 3]                # noise seed (uniform noise) and frequencies (sines, +-20 %)
payload = [0.0, 0.5]             # kg on the last body, in the plant only, from t = 0
                                 # (serial and URDF robots; others: reported, skipped)
duration = 10.0                  # s per run (default: the experiment's)
success_error = 0.05             # a run succeeds: no divergence, no error status, rms below
```

Every run goes to the Dask runner (`pyadapt.studies.runner`). Writes `runs.csv` (one row per run:
factor levels, metrics, success), `summary.json` (success rate and median rms error per level
of each factor) and `success_by_factor.png`, `error_by_factor.png`.
"""
from __future__ import annotations

import csv
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np

from pyadapt.studies.experiment import ExperimentError, load_experiment
from pyadapt.sim.payload import supported as payload_supported
from pyadapt.studies.runner import (Runner, check_c_experiment, experiment_to_dict, run_closed_loop,
                     study_settings)

FACTORS = ("initial_error", "encoder_bits", "amplitude", "seeds", "payload")
DEFAULTS = {"design": "grid", "samples": 40, "seed": 0, "initial_error": [0.0, 0.3],
            "encoder_bits": None, "amplitude": [1.0], "seeds": [1], "payload": None,
            "duration": None, "success_error": 0.05}



def load_settings(path) -> dict:
    s = study_settings(path, "sweep", DEFAULTS)
    if s["design"] not in ("grid", "random"):
        raise ExperimentError(path, "sweep.design", "expected 'grid' or 'random'")
    for key in ("samples",):
        if isinstance(s[key], bool) or not isinstance(s[key], int) or s[key] < 1:
            raise ExperimentError(path, f"sweep.{key}", "expected a positive integer")
    if isinstance(s["seed"], bool) or not isinstance(s["seed"], int) or s["seed"] < 0:
        raise ExperimentError(path, "sweep.seed", "expected a non-negative integer")
    for key in FACTORS:
        v = s[key]
        if v is None:
            continue
        if not isinstance(v, list) or not v or not all(
                isinstance(a, (int, float)) and not isinstance(a, bool) and a >= 0 for a in v):
            raise ExperimentError(path, f"sweep.{key}",
                                  "expected a non-empty list of non-negative numbers")
    if s["encoder_bits"] is not None and not all(
            isinstance(b, int) and 1 <= b <= 32 for b in s["encoder_bits"]):
        raise ExperimentError(path, "sweep.encoder_bits", "expected integers in 1..32")
    if not all(isinstance(b, int) for b in s["seeds"]):
        raise ExperimentError(path, "sweep.seeds", "expected integers")
    if not all(a > 0 for a in s["amplitude"]):
        raise ExperimentError(path, "sweep.amplitude", "expected positive scales")
    for key in ("duration", "success_error"):
        v = s[key]
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0):
            raise ExperimentError(path, f"sweep.{key}", "expected a positive number")
    return s


def design(s: dict, exp, model) -> tuple[list, list]:
    """(factor names, list of level tuples) of the grid or random design; payload is left
    out (and reported) for robots without link inertias."""
    levels = {"initial_error": s["initial_error"],
              "encoder_bits": s["encoder_bits"] or [exp.noise.get("bits", 12)],
              "amplitude": s["amplitude"], "seeds": s["seeds"]}
    if s["payload"] is not None and payload_supported(model):
        levels["payload"] = s["payload"]
    names = list(levels)
    if s["design"] == "grid":
        return names, list(itertools.product(*(levels[k] for k in names)))
    rng = np.random.default_rng(s["seed"])
    return names, [tuple(levels[k][rng.integers(len(levels[k]))] for k in names)
                   for _ in range(s["samples"])]


def make_run(base: dict, model, point: dict, s: dict, index: int) -> dict:
    from pyadapt.studies.tune import trial_runs

    e = dict(base)
    if e["noise"].get("kind", "none") == "none":
        e["noise"] = {"kind": "quantize", "bits": int(point["encoder_bits"])}
    else:
        e["noise"] = {**e["noise"], "bits": int(point["encoder_bits"])}
    one = {"amplitudes": [point["amplitude"]], "seeds": [int(point["seeds"])],
           "duration": s["duration"]}
    if point.get("payload"):   # kg on the last body, the plant only, from the start
        e["payload"] = {"link": model.joints[-1], "mass": float(point["payload"]),
                        "offset": [0.0, 0.0, 0.0], "time": 0.0}
    run = trial_runs(e, one)[0]
    signs = np.random.default_rng([s["seed"], index]).choice([-1.0, 1.0], model.p)
    theta0 = model.theta_true * (1.0 + point["initial_error"] * signs)
    run["theta0"] = theta0.tolist()
    return run


def sweep(path, out, scheduler=None, workers=2, progress=True) -> dict:
    exp = load_experiment(path)
    check_c_experiment(exp)
    s = load_settings(path)
    model = exp.model()
    base = experiment_to_dict(exp)
    names, points = design(s, exp, model)
    runs = [make_run(base, model, dict(zip(names, pt)), s, i) for i, pt in enumerate(points)]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(runs), desc="sweep runs", unit="run")
    t0 = time.perf_counter()
    with Runner(scheduler, workers) as runner:
        results = runner.map(run_closed_loop, runs, bar)
        n_workers = runner.n_workers
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    rows = []
    for pt, res in zip(points, results):
        ok = (not res["diverged"] and res["status_events"] == 0
              and res["rms_error"] < s["success_error"])
        rows.append({**dict(zip(names, pt)), "rms_error": res["rms_error"],
                     "peak_error": res["peak_error"], "hf_rel": res["hf_rel"],
                     "saturation": res["saturation"], "status_events": res["status_events"],
                     "diverged": res["diverged"], "diverged_at": res["diverged_at"],
                     "success": ok})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    by_factor = {}
    for k in names:
        by_factor[k] = []
        for level in sorted({r[k] for r in rows}):
            sel = [r for r in rows if r[k] == level]
            errs = [r["rms_error"] for r in sel if not r["diverged"]]
            by_factor[k].append({"level": level, "runs": len(sel),
                                 "success_rate": sum(r["success"] for r in sel) / len(sel),
                                 "median_rms_error": float(np.median(errs)) if errs else None})
    skipped = []
    if s["payload"] is not None and not payload_supported(model):
        skipped.append({"factor": "payload", "levels": s["payload"],
                        "reason": f"robot {model.name!r} has no link inertias to carry a "
                                  "payload (only serial and URDF robots do): not swept"})
    summary = {"experiment": str(path), "robot": model.name, "controller": exp.controller,
               "design": s["design"], "runs": len(rows),
               "success_rate": sum(r["success"] for r in rows) / len(rows),
               "by_factor": by_factor, "skipped": skipped, "wall_seconds": wall,
               "workers": n_workers, "settings": s}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    figures(out, by_factor)
    return summary


def figures(out, by_factor):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(by_factor)
    for what, fname, label in (("success_rate", "success_by_factor.png", "success rate"),
                               ("median_rms_error", "error_by_factor.png",
                                "median rms error (2nd half)")):
        fig, axes = plt.subplots(1, k, figsize=(3 * k, 3), squeeze=False)
        for ax, (name, rows) in zip(axes[0], by_factor.items()):
            xs = [str(r["level"]) for r in rows]
            ys = [r[what] if r[what] is not None else math.nan for r in rows]
            ax.bar(xs, ys)
            ax.set_xlabel(name)
            if what != "success_rate" and any(math.isfinite(y) and y > 0 for y in ys):
                ax.set_yscale("log")
        axes[0][0].set_ylabel(label)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=120)
        plt.close(fig)
