"""Gains on the Carleton lab twin: the paper's hand-tuned sets (Sec. 6: Lee-Khalil Gamma = 0.3,
Craig Gamma = 0.1, the EKF's Q1/R) against the model-based starting gains and, when given, the
sets `pyadapt tune` found (tuned on the rigid model in C; the twin adds what the model lacks:
structural modes, friction, the 12-bit DAC and tachometer), with the protocol of
`pyadapt.studies.lab` (PD phase, then the Warshaw trajectory).

Columns per run: error band (the widest steady-state band |max - min| of the resolver error over
the last 40 % of the run, over the links), torque HF RMS (above 5 Hz, the largest link) and
saturation (the largest link's fraction of samples at the actuator limit).
`pyadapt gains carleton --lab [--tuned DIR ...]` runs it (`--duration` s of the trajectory).
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

from pyadapt.studies.experiment import ExperimentError, check_renamed
from pyadapt.studies.lab import LabRun, lab_metrics, run_lab

TORQUE_LIMIT = 8.5   # Nm, the twin's DAC/amplifier limit (Sec. 2.2)
PAPER_IDS = {"lee-khalil": ("lk-g0.3", 0.3), "craig": ("craig-g0.1", 0.1), "ekf": ("ekf", None)}


def columns(m: dict) -> dict:
    if m.get("diverged"):
        return {"diverged": True, "error_band": None, "torque_hf_rms": None, "saturation": None}
    band = max(hi - lo for hi, lo in m["steady_error_bounds"])
    return {"diverged": False, "error_band": band, "torque_hf_rms": max(m["torque_hf_rms"]),
            "saturation": max(m["saturation_fraction"])}


def compare(model_gains: dict, tuned: dict, duration=150.0, backend="c") -> list:
    """Rows {controller, set, error_band, torque_hf_rms, saturation, diverged}; `model_gains`
    and `tuned` map a controller to its [params] table."""
    rows = []
    for controller, (pid, gamma) in PAPER_IDS.items():
        sets = [("paper", LabRun(pid, controller, gamma, duration=duration))]
        if controller in model_gains:
            p = dict(model_gains[controller])
            sets.append(("model-based", LabRun(f"{controller}-model", controller,
                                               p.pop("gamma", None), p, duration)))
        if controller in tuned:
            p = dict(tuned[controller])
            sets.append(("tuned", LabRun(f"{controller}-tuned", controller, p.pop("gamma", None),
                                         p, duration)))
        for label, run in sets:
            res = run_lab(run, backend=backend)
            rows.append({"controller": controller, "set": label, **columns(lab_metrics(run, res))})
    return rows


def run_twin(run: dict) -> dict:
    """One `pyadapt tune` run on the lab twin (`[tune] plant = "lab-twin"`): the experiment's
    controller and params on the twin's protocol for its duration, in C. Returns the runner's
    metric keys: rms_error := the error band (rad), hf_rel := torque HF RMS / 8.5 Nm (largest
    link, above 5 Hz), saturation (largest link's fraction), no status events."""
    import time

    from pyadapt.studies.runner import experiment_from_dict

    t0 = time.perf_counter()
    exp = experiment_from_dict(run["experiment"])
    params = dict(exp.params)
    lab = LabRun(f"{exp.controller}-trial", exp.controller, params.pop("gamma", None), params,
                 exp.duration)
    res = run_lab(lab, backend="c")
    c = columns(lab_metrics(lab, res))
    if c["diverged"]:
        return {"rms_error": math.inf, "peak_error": math.inf, "hf_rel": math.inf,
                "saturation": 1.0, "status_events": 0, "status_rate": 0.0, "diverged": True,
                "diverged_at": float(res["t"][-1]) if len(res["t"]) else 0.0,
                "duration": exp.duration, "seconds": time.perf_counter() - t0}
    return {"rms_error": c["error_band"], "peak_error": c["error_band"],
            "hf_rel": c["torque_hf_rms"] / TORQUE_LIMIT, "saturation": c["saturation"],
            "status_events": 0, "status_rate": 0.0, "diverged": False, "diverged_at": None,
            "duration": exp.duration, "seconds": time.perf_counter() - t0}


def load_tuned(folders) -> dict:
    """{controller: params} from `pyadapt tune` output folders (their best.toml)."""
    out = {}
    for folder in folders:
        path = Path(folder) / "best.toml"
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ExperimentError(path, None, "no best.toml: not a `pyadapt tune` folder") from None
        check_renamed(path, data["params"])
        out[data["controller"]] = data["params"]
    return out


def format_rows(rows) -> str:
    lines = ["| controller | gains | error band (rad) | torque HF RMS (Nm) | saturation |",
             "|---|---|---:|---:|---:|"]
    for r in rows:
        if r["diverged"]:
            lines.append(f"| {r['controller']} | {r['set']} | diverged | | |")
        else:
            lines.append(f"| {r['controller']} | {r['set']} | {r['error_band']:.4f} | "
                         f"{r['torque_hf_rms']:.4f} | {r['saturation']:.3f} |")
    return "\n".join(lines)
