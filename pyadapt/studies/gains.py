"""`pyadapt gains`: the model-based starting gains of one robot as an experiment file.

The rules live in `modelgen.gains` (plain numpy, shared with the generated C initialisers
`<name>_<ctrl>_default_config()`, so an experiment file written here and the firmware's
defaults hold the same numbers); docs/gains.md explains them. This module turns a `GainSet`
into the `[params]` table of an experiment file that `pyadapt simulate` runs as is.
"""
from __future__ import annotations

import functools
import math
import os
from pathlib import Path

import numpy as np

from modelgen.gains import GainSet, joint_ranges, model_based_gains

from pyadapt.studies.experiment import ExperimentError
from pyadapt.model import ROBOTS_DIR, load_robot

CONTROLLERS = ("lee-khalil", "craig", "ekf")
DEFAULT_DURATION = 30.0


def resolve_robot(spec_or_robot: str, arg: str = "SPEC_OR_ROBOT") -> str:
    """A bundled robot name or an existing spec path (ExperimentError otherwise, naming the
    missing file or the argument `arg`)."""
    if spec_or_robot.endswith(".toml"):
        path = Path(spec_or_robot)
        if not path.is_file():
            raise ExperimentError(spec_or_robot, None, "spec file not found")
        return str(path.resolve())
    if not (ROBOTS_DIR / f"{spec_or_robot}.toml").is_file():
        raise ExperimentError(arg, None, f"no bundled robot {spec_or_robot!r} in "
                              f"{ROBOTS_DIR} (give a spec path ending in .toml)")
    return spec_or_robot


@functools.lru_cache(maxsize=None)
def robot_gains(spec_or_robot: str):
    """(RobotModel, GainSet) of a bundled robot name or spec path; once per process (bench and
    the fault campaign set each controller up several times)."""
    model = load_robot(resolve_robot(spec_or_robot))
    return model, model_based_gains(model.spec, model.deriv)


def default_trajectory(model) -> dict:
    """Prefiltered sines about the centre of the joint ranges, a quarter of each range wide
    (at most 0.3 rad or m): a motion every robot can follow."""
    ranges = joint_ranges(model.spec)
    centre = 0.5 * (ranges[:, 0] + ranges[:, 1])
    amp = np.minimum(0.125 * (ranges[:, 1] - ranges[:, 0]), 0.3)
    return {"kind": "sines", "y0": [round(float(c), 6) for c in centre],
            "amplitude": [round(float(a), 6) for a in amp]}


def experiment_dict(model, gs: GainSet, controller: str, robot_ref: str,
                    duration: float = DEFAULT_DURATION) -> dict:
    """A complete experiment (same keys as an experiment file) running the model-based gains."""
    if controller not in CONTROLLERS:
        raise ExperimentError("--controller", None, f"expected one of {', '.join(CONTROLLERS)}")
    return {
        "description": f"model-based starting gains for {model.name} ({controller}), "
                       f"Ts = {gs.Ts} s, {gs.encoder_bits}-bit encoders (pyadapt gains)",
        "robot": robot_ref,
        "controller": controller,
        "mode": "sampled",
        "duration": float(duration),
        "Ts": gs.Ts,
        "seed": 1,
        "trajectory": default_trajectory(model),
        "noise": {"kind": "quantize", "bits": gs.encoder_bits},
        "params": gs.experiment_params(controller),
    }


def gains_experiment(robot: str, controller: str):
    """The validated Experiment running a robot's model-based starting gains (a bundled name or
    a spec path; ExperimentError naming --robot if it is neither)."""
    from pyadapt.studies.experiment import Experiment, validate

    ref = resolve_robot(robot, "--robot")
    model, gs = robot_gains(ref)
    data = experiment_dict(model, gs, controller, ref)
    return validate(Experiment(robot=ref, source=f"pyadapt gains {robot}",
                               **{k: v for k, v in data.items() if k != "robot"}))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"cannot write {v!r} to TOML")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(data: dict) -> str:
    """Top-level scalars first, then one [table] per dict (the experiment-file layout)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()
                                       if not isinstance(vv, dict)]
            for kk, vv in v.items():
                if isinstance(vv, dict):
                    lines += ["", f"[{k}.{kk}]"] + [f"{a} = {_toml_value(b)}"
                                                    for a, b in vv.items()]
    return "\n".join(lines) + "\n"


def robot_reference(robot: str, out_file: Path) -> str:
    """The experiment's `robot` value: a bundled name, or the spec path relative to the file."""
    if not robot.endswith(".toml"):
        return robot
    return os.path.relpath(robot, Path(out_file).resolve().parent)


def format_gains(model, gs: GainSet, controllers=CONTROLLERS) -> str:
    def fmt(v):
        if isinstance(v, (list, tuple, np.ndarray)):
            return "[" + ", ".join(f"{x:.4g}" for x in np.ravel(v)) + "]"
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    inert = gs.inertia
    lines = [f"{model.name}: n = {gs.n}, p = {gs.p}, Ts = {gs.Ts} s, {gs.encoder_bits}-bit "
             f"encoders, torque limits {fmt(gs.torque_limit) if gs.torque_limit.any() else 'none'}",
             f"  M(q) at the initial estimates over {inert['samples']} sampled positions: "
             f"diagonal max {fmt(inert['diag_max'])}, min {fmt(inert['diag_min'])}, "
             f"eigenvalues {inert['eig_min']:.4g} .. {inert['eig_max']:.4g}"]
    for c in controllers:
        params = gs.experiment_params(c)
        lines.append(f"  {c}: " + ", ".join(f"{k} = {fmt(v)}" for k, v in params.items()))
    return "\n".join(lines)
