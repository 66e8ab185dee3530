"""The physical-parameter study (`pyadapt physical`): base vs physical parameter sets under the
settings that drift with base parameters.

For the UR5 and the Panda and each controller, the robot's experiment file
(experiments/<robot>_<controller>.toml) is run on the C core with 14-bit encoders and the
settings that make the base-parameter laws drift (Lee-Khalil: lambda0 = 0.5, epsilon = 10 ms;
every controller: scale_by_initial = false, i.e. unscaled Gamma / Q2 / P0), once with the
bundled base-parameter robot and once with its physical twin (experiments/robots/
<robot>_physical.toml: the per-link standard parameters, kept physically consistent by the
projection of modelgen.physical). Each run reports what metrics.json reports: the smallest
eigenvalue of M(q_hat, theta_hat), the samples where it is not positive, the samples where a
body's estimate is not physically consistent (physical set), the status counts, and the peak
tracking error over the whole run and over its last 10 s. The estimates are checked at every
sample (the EKF's at every 10th: LOG_EVERY).

With `payload=True` (`pyadapt physical --payload`) the runs use the experiment files' own gains
and encoders instead, and the plant (only) picks up PAYLOAD_KG on its last body at PAYLOAD_AT s
(`[payload]`, pyadapt.sim.payload): each row reports the time until the tracking error is back
within 2x the pre-payload error and, for the physical set, the estimated added mass.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pyadapt.studies.experiment import load_experiment
from pyadapt.status import status_counts

from pyadapt.paths import EXPERIMENTS
ROBOTS = ("ur5", "panda")
CONTROLLERS = ("lee-khalil", "craig", "ekf")
SETS = ("physical", "base")
BITS = 14
# logged samples: every one, except the EKF's every 10th (its state carries the covariance:
# 300 s of the Panda's 84 x 84 P would be 8.6 GB); the C core projects at every step regardless
LOG_EVERY = {"lee-khalil": 1, "craig": 1, "ekf": 10}
PAYLOAD_KG, PAYLOAD_AT, PAYLOAD_OFFSET = 2.0, 10.0, (0.0, 0.0, 0.05)   # on the last body, m
DRIFT = {"lee-khalil": {"lambda0": 0.5, "epsilon": 0.01, "scale_by_initial": False},
         "craig": {"scale_by_initial": False},
         "ekf": {"scale_by_initial": False}}


def study_experiment(robot, controller, pset, duration, payload=False):
    """The experiment of one run (module docstring); payload: the experiment file's own gains
    and encoders, with PAYLOAD_KG on the last body from PAYLOAD_AT s in the plant only."""
    exp = load_experiment(EXPERIMENTS / f"{robot}_{controller.replace('-', '_')}.toml")
    spec = robot if pset == "base" else str(EXPERIMENTS / "robots" / f"{robot}_physical.toml")
    if payload:
        exp = dataclasses.replace(exp, robot=spec, duration=duration)
        model = exp.model()
        exp.payload = {"link": model.joints[-1], "mass": PAYLOAD_KG,
                       "offset": list(PAYLOAD_OFFSET), "time": PAYLOAD_AT}
        return exp
    return dataclasses.replace(exp, robot=spec, duration=duration,
                               params={**exp.params, **DRIFT[controller]},
                               noise={"kind": "quantize", "bits": BITS})


def run_one(item):
    """One run on the C core; returns its row."""
    from pyadapt.metrics import mass_and_consistency
    from pyadapt.sim.payload import payload_metrics
    from pyadapt.sim.simulate import simulate
    from pyadapt.trajectories import make_trajectory

    robot, controller, pset, duration, payload = item
    exp = study_experiment(robot, controller, pset, duration, payload)
    model = exp.model()
    result = simulate(model, exp.make_controller(model), make_trajectory(exp.trajectory, model.n),
                      exp.make_sensor(), exp.sim_config(log_every=LOG_EVERY[controller]),
                      backend="c", theta_switch=exp.plant_switch(model))
    err = np.abs(result.error).max(axis=1) if result.error.size else np.zeros(0)
    tail = result.t >= result.t[-1] - 10.0 if result.t.size else np.zeros(0, bool)
    return {"robot": robot, "controller": controller, "parameters": pset, "p": model.p,
            "duration": float(len(result.status) * exp.Ts),
            **mass_and_consistency(result, model),
            "status_counts": status_counts(result.status),
            "peak_error": float(err.max()) if err.size else None,
            "final_peak_error": float(err[tail].max()) if err.size else None,
            "diverged": bool(result.diverged),
            **({"payload": payload_metrics(result, exp.payload_spec(), model)} if payload
               else {})}


def run_study(robots=ROBOTS, controllers=CONTROLLERS, sets=SETS, duration=300.0, workers=2,
              progress=True, payload=False):
    from pyadapt.studies.runner import pool_unordered

    items = [(r, c, s, duration, payload) for r in robots for c in controllers for s in sets]
    rows = []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(items), desc="physical study", unit="run")
    for row in pool_unordered(run_one, items, workers):
        rows.append(row)
        if bar:
            bar.update()
    if bar:
        bar.close()
    order = {it[:3]: k for k, it in enumerate(items)}   # robot, controller, set
    return sorted(rows, key=lambda r: order[(r["robot"], r["controller"], r["parameters"])])


def format_payload_table(rows) -> str:
    lines = [f"| robot | controller | parameters | error before (rad) | peak after (rad) | "
             f"recovery to 2x (s) | estimated payload (kg, true {PAYLOAD_KG:g}) | M̂ not PD | "
             "PA_ERR_STATE |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p = r["payload"]
        rec = "not within the run" if p["payload_recovery_time"] is None else \
            f"{p['payload_recovery_time']:.2f}"
        mass = "– (base set)" if p["estimated_payload_mass"] is None else \
            f"{p['estimated_payload_mass']:.3f}"
        pre = "–" if p["pre_payload_error"] is None else f"{p['pre_payload_error']:.3g}"
        peak = "–" if p["peak_error_after_payload"] is None else \
            f"{p['peak_error_after_payload']:.3g}"
        lines.append(f"| {r['robot']} | {r['controller']} | {r['parameters']} | {pre} | {peak} | "
                     f"{rec}{' (diverged)' if r['diverged'] else ''} | {mass} | "
                     f"{r['mass_not_pd_samples']} | {r['status_counts'].get('PA_ERR_STATE', 0)} |")
    return "\n".join(lines)


def format_table(rows) -> str:
    lines = ["| robot | controller | parameters | p | min eig M̂ | M̂ not PD (samples) | "
             "inconsistent (samples) | PA_ERR_STATE | peak error (rad) | last 10 s (rad) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        inc = "–" if r["physically_inconsistent_samples"] is None else \
            r["physically_inconsistent_samples"]
        div = " (diverged)" if r["diverged"] else ""
        lines.append(f"| {r['robot']} | {r['controller']} | {r['parameters']} | {r['p']} | "
                     f"{r['min_mass_eig']:.3g} | {r['mass_not_pd_samples']} | {inc} | "
                     f"{r['status_counts'].get('PA_ERR_STATE', 0)} | {r['peak_error']:.3g}{div} | "
                     f"{r['final_peak_error']:.3g} |")
    return "\n".join(lines)
