"""Experiment files (TOML) and running them.

```toml
robot = "planar2"             # bundled robot name or a spec path (relative to this file)
controller = "lee-khalil"     # lee-khalil | craig | ekf | computed-torque
mode = "sampled"              # sampled | continuous
integrator = "rk4"            # rk4 | discrete: how the controller advances over a sample
duration = 60.0               # s
Ts = 0.001                    # sample time, s
plant_substeps = 1            # plant RK4 steps per sample
seed = 1                      # measurement-noise seed
[trajectory]                  # pyadapt.trajectories.make_trajectory
kind = "square"
[noise]                       # pyadapt.sim.measurement.PositionSensor
kind = "uniform"              # none | uniform | quantize
bits = 12
[params]                      # fields of the controller's config dataclass
gamma = 1.0
[payload]                     # optional, pyadapt.sim.payload: the plant (only) picks up a point mass
link = "q3"                   # joint name: the body that joint moves carries it
mass = 2.0                    # kg
offset = [0.0, 0.0, 0.05]     # m, in that body's frame (default: its origin)
time = 10.0                   # s, from the first sample at or after this
```
Bad input raises ExperimentError naming the file and key (the CLI exits 2).
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from modelgen import config_schema, untrusted

from pyadapt.controllers.baselines import ComputedTorque, ComputedTorqueConfig
from pyadapt.studies.budget import check_run
from pyadapt.controllers.base import INTEGRATORS, RENAMED
from pyadapt.controllers.craig import Craig, CraigConfig
from pyadapt.controllers.ekf import EKF, EKFConfig
from pyadapt.controllers.lee_khalil import LeeKhalil, LeeKhalilConfig
from pyadapt.sim.measurement import PositionSensor
from pyadapt.model import ROBOTS_DIR, load_robot
from pyadapt.sim.simulate import SimConfig
from pyadapt.trajectories import make_trajectory

CONTROLLERS = {
    "lee-khalil": (LeeKhalil, LeeKhalilConfig),
    "craig": (Craig, CraigConfig),
    "ekf": (EKF, EKFConfig),
    "computed-torque": (ComputedTorque, ComputedTorqueConfig),
}
TOP_KEYS = {"robot", "controller", "mode", "integrator", "duration", "Ts", "plant_substeps", "seed",
            "trajectory", "noise", "params", "payload", "description", "divergence_error",
            "tune", "sweep"}   # [tune] / [sweep]: read by pyadapt tune / sweep, ignored here
PAYLOAD_KEYS = ("link", "mass", "offset", "time")
STUDY_TABLES = ("tune", "sweep")


class ExperimentError(ValueError):
    def __init__(self, path, key, what):
        where = f"{path}: {key}" if key else str(path)
        super().__init__(f"{where}: {what}")


@dataclass
class Experiment:
    robot: str
    controller: str
    mode: str = "sampled"
    integrator: str = "rk4"          # the controller's (controller.INTEGRATORS)
    duration: float = 60.0
    Ts: float = 1e-3
    plant_substeps: int = 1
    seed: int = 1
    trajectory: dict = field(default_factory=lambda: {"kind": "square"})
    noise: dict = field(default_factory=lambda: {"kind": "none"})
    params: dict = field(default_factory=dict)
    description: str = ""
    divergence_error: float = 10.0
    payload: dict | None = None      # [payload] table (validate() normalises it)
    source: str = "<dict>"

    def model(self):
        return load_robot(self.robot)

    def make_controller(self, model):
        cls, cfg_cls = CONTROLLERS[self.controller]
        params = dict(self.params)
        if self.integrator != "rk4":          # the baselines have no integrator field
            params["integrator"] = self.integrator
        if cfg_cls is EKFConfig:
            params.setdefault("Ts", self.Ts)
            if "P0" in params and not isinstance(params["P0"], list):
                params["P0"] = [params["P0"]] * (2 * model.n + model.p)
        return cls(model, cfg_cls(**params))

    def make_sensor(self):
        return PositionSensor(self.noise.get("kind", "none"), bits=self.noise.get("bits", 12),
                              seed=self.seed)

    def sim_config(self, log_every=1):
        return SimConfig(Ts=self.Ts, duration=self.duration, mode=self.mode,
                         plant_substeps=self.plant_substeps,
                         divergence_error=self.divergence_error, log_every=log_every)

    def payload_spec(self):
        """The validated [payload] as a pyadapt.sim.payload.Payload, or None."""
        from pyadapt.sim.payload import Payload

        if self.payload is None:
            return None
        p = self.payload
        return Payload(p["link"], p["mass"], tuple(p["offset"]), p["time"])

    def plant_switch(self, model):
        """(k, theta_after) of the payload for simulate(theta_switch=...), or None."""
        from pyadapt.sim.payload import payload_delta, switch_step

        spec = self.payload_spec()
        if spec is None:
            return None
        delta = payload_delta(model, spec.link, spec.mass, spec.offset)
        return switch_step(spec.time, self.Ts), model.theta_true + delta

    def label(self):
        integ = "" if self.integrator == "rk4" else f" {self.integrator}"
        return (f"{self.robot} {self.controller} {self.mode}{integ} "
                f"noise={self.noise.get('kind')}")


def _number(path, key, value, positive=True):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ExperimentError(path, key, f"expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise ExperimentError(path, key, f"must be positive, got {value!r}")
    return value


# controller parameters that must be positive, or non-negative: the configs' table
# (modelgen.config_schema), which the C *_init checks enforce too (tests/modelgen/test_config_schema.py)
POSITIVE = config_schema.positive()
NON_NEGATIVE = config_schema.non_negative()
INTEGER_FIELDS = config_schema.integer_fields()   # C int or long: an integer in the file


def _check_param(path, key, value, fld):
    """Type and range of one [params] entry, by its dataclass field's default."""
    default = fld.default if fld.default is not dataclasses.MISSING else fld.default_factory()
    where = f"params.{key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ExperimentError(path, where, f"expected true or false, got {value!r}")
        return
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ExperimentError(path, where, f"expected a string, got {value!r}")
        return
    if key in INTEGER_FIELDS:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ExperimentError(path, where, f"expected an integer, got {value!r}")
        return
    values = value if isinstance(value, list) else [value]
    if not values:
        raise ExperimentError(path, where, "expected a number or a list of numbers")
    for v in values:
        _number(path, where, v, positive=False)
        if key in POSITIVE and not v > 0:
            raise ExperimentError(path, where, f"must be positive, got {v!r}")
        if key in NON_NEGATIVE and v < 0:
            raise ExperimentError(path, where, f"must not be negative, got {v!r}")


def check_renamed(path, params: dict):
    """A [params] key that was renamed (controller.RENAMED, e.g. kd -> kv) is bad input naming
    the file, the key and its new name."""
    for key in params:
        if key in RENAMED:
            raise ExperimentError(path, f"params.{key}", f"renamed to {RENAMED[key]}")


def _culprit(exp: Experiment, model) -> str:
    """The [params] key whose list makes the controller fail (a gain list of the wrong length
    otherwise surfaces as numpy's broadcast message), with the lengths it accepts."""
    lists = [k for k, v in exp.params.items() if isinstance(v, list)]
    scalars = {k: v for k, v in exp.params.items() if k not in lists}
    try:   # a scalar at fault (e.g. an integer field out of range): the one its message names
        dataclasses.replace(exp, params=scalars).make_controller(model)
    except (ValueError, TypeError) as exc:
        named = [k for k in scalars if str(exc).startswith(k + " ")]
        return f"params.{named[0]}" if named else "params"
    for key in lists:
        alone = {k: v for k, v in exp.params.items() if k == key or k not in lists}
        try:
            dataclasses.replace(exp, params=alone).make_controller(model)
        except (ValueError, TypeError):
            sizes = sorted({model.n, model.p, 2 * model.n + model.p})
            ok = [k for k in sizes if _builds(exp, model, alone, key, k)]
            raise ExperimentError(exp.source, f"params.{key}", f"a list of "
                                  f"{len(exp.params[key])} values does not fit: expected a "
                                  f"number or a list of {' or '.join(map(str, ok)) or '?'} "
                                  f"(n = {model.n} joints, p = {model.p} parameters)") from None
    return "params"


def _builds(exp, model, params, key, length) -> bool:
    trial = dict(params, **{key: [float(params[key][0])] * length})
    try:
        dataclasses.replace(exp, params=trial).make_controller(model)
        return True
    except (ValueError, TypeError):
        return False


def validate(exp: Experiment) -> Experiment:
    """Check every field (builds the robot, controller, sensor and trajectory once)."""
    path = exp.source
    if not isinstance(exp.controller, str) or exp.controller not in CONTROLLERS:
        raise ExperimentError(path, "controller", f"unknown controller {exp.controller!r} "
                              f"(expected one of {', '.join(CONTROLLERS)})")
    if exp.mode not in ("sampled", "continuous"):
        raise ExperimentError(path, "mode", f"expected 'sampled' or 'continuous', got {exp.mode!r}")
    if exp.integrator not in INTEGRATORS:
        raise ExperimentError(path, "integrator", f"expected one of "
                              f"{', '.join(map(repr, INTEGRATORS))}, got {exp.integrator!r}")
    if exp.integrator != "rk4" and (exp.mode != "sampled" or exp.controller == "computed-torque"
                                    or exp.params.get("full_state")):
        raise ExperimentError(path, "integrator", f"{exp.integrator!r} applies to the sampled "
                              "mode of the output-feedback controllers (lee-khalil, craig, ekf)")
    if "integrator" in exp.params:
        raise ExperimentError(path, "params.integrator", "set it at the top level of the file "
                              "(integrator = \"rk4\" or \"discrete\")")
    for key in ("duration", "Ts", "divergence_error"):
        _number(path, key, getattr(exp, key))
    if not isinstance(exp.plant_substeps, int) or exp.plant_substeps < 1:
        raise ExperimentError(path, "plant_substeps", "expected a positive integer")
    if not isinstance(exp.seed, int) or isinstance(exp.seed, bool) or exp.seed < 0:
        raise ExperimentError(path, "seed", "expected a non-negative integer")
    if exp.duration < exp.Ts:
        raise ExperimentError(path, "duration", f"must be at least one sample (Ts = {exp.Ts})")
    extra = sorted(set(exp.noise) - {"kind", "bits"})
    if extra:
        raise ExperimentError(path, f"noise.{extra[0]}", "unknown key (allowed: bits, kind)")
    try:
        model = exp.model()
    except Exception as exc:
        raise ExperimentError(path, "robot", str(exc)) from None
    cfg_cls = CONTROLLERS[exp.controller][1]
    fields = {f.name: f for f in dataclasses.fields(cfg_cls)}
    check_renamed(path, exp.params)
    for key, value in exp.params.items():
        if key not in fields:
            raise ExperimentError(path, f"params.{key}", f"unknown parameter for {exp.controller} "
                                  f"(allowed: {', '.join(sorted(fields))})")
        _check_param(path, key, value, fields[key])
    try:
        controller = exp.make_controller(model)
    except (ValueError, TypeError) as exc:
        raise ExperimentError(path, _culprit(exp, model), str(exc)) from None
    check_run(ExperimentError, path, n=model.n, nz=len(controller.z), duration=exp.duration,
              Ts=exp.Ts, substeps=exp.plant_substeps)
    try:
        exp.make_sensor()
    except ValueError as exc:
        raise ExperimentError(path, "noise", str(exc)) from None
    try:
        make_trajectory(exp.trajectory, model.n)
    except (ValueError, TypeError) as exc:
        raise ExperimentError(path, "trajectory", str(exc)) from None
    if exp.payload is not None:
        exp.payload = _check_payload(exp, model)
    return exp


def _check_payload(exp: Experiment, model) -> dict:
    """The [payload] table, checked against the robot (names the key at fault)."""
    from pyadapt.sim.payload import PayloadError, payload_delta

    path, table = exp.source, exp.payload
    if not isinstance(table, dict):
        raise ExperimentError(path, "payload", "expected a table")
    extra = sorted(set(table) - set(PAYLOAD_KEYS))
    if extra:
        raise ExperimentError(path, f"payload.{extra[0]}",
                              f"unknown key (allowed: {', '.join(PAYLOAD_KEYS)})")
    for key in ("link", "mass", "time"):
        if key not in table:
            raise ExperimentError(path, f"payload.{key}", "missing required key")
    link = table["link"]
    if not isinstance(link, str):
        raise ExperimentError(path, "payload.link", f"expected a joint name, got {link!r}")
    mass = _number(path, "payload.mass", table["mass"], positive=False)
    if mass < 0:
        raise ExperimentError(path, "payload.mass", f"must not be negative, got {mass!r}")
    offset = table.get("offset", [0.0, 0.0, 0.0])
    if not isinstance(offset, list) or len(offset) != 3:
        raise ExperimentError(path, "payload.offset", f"expected three numbers (m), got {offset!r}")
    for v in offset:
        _number(path, "payload.offset", v, positive=False)
    time = _number(path, "payload.time", table["time"], positive=False)
    if not 0 <= time <= exp.duration:
        raise ExperimentError(path, "payload.time", f"must lie in [0, duration = "
                              f"{exp.duration}] s, got {time!r}")
    try:
        payload_delta(model, link, mass, offset)
    except PayloadError as exc:
        raise ExperimentError(path, f"payload.{exc.key}" if exc.key else "payload",
                              str(exc)) from None
    return {"link": link, "mass": float(mass), "offset": [float(v) for v in offset],
            "time": float(time)}


def load_experiment(path) -> Experiment:
    path = Path(path)
    data = untrusted.parse_toml(ExperimentError, path, untrusted.read_limited(
        ExperimentError, path, None, untrusted.MAX_SPEC_BYTES))
    extra = sorted(set(data) - TOP_KEYS)
    if extra:
        raise ExperimentError(path, extra[0], f"unknown key (allowed: {', '.join(sorted(TOP_KEYS))})")
    for required in ("robot", "controller"):
        if required not in data:
            raise ExperimentError(path, required, "missing required key")
    robot = data["robot"]
    if not isinstance(robot, str):
        raise ExperimentError(path, "robot", "expected a robot name or spec path")
    if robot.endswith(".toml"):
        robot = os.path.abspath(path.parent / robot)   # not resolve(): symlink loops
    elif not (ROBOTS_DIR / f"{robot}.toml").exists():
        raise ExperimentError(path, "robot", f"no bundled robot {robot!r} in {ROBOTS_DIR}")
    for table in ("trajectory", "noise", "params", "payload"):
        if table in data and not isinstance(data[table], dict):
            raise ExperimentError(path, table, "expected a table")
    fields = {k: v for k, v in data.items() if k != "robot" and k not in STUDY_TABLES}
    exp = Experiment(robot=robot, source=str(path), **fields)
    return validate(exp)


def c_supported(exp: Experiment) -> bool:
    """Whether the C core implements this experiment's controller."""
    return exp.controller in ("lee-khalil", "craig", "ekf") and not exp.params.get("full_state")


def run_experiment(exp: Experiment, backend: str = "python", progress: bool = False,
                   log_every: int = 1):
    """Simulate one experiment; returns (SimResult, metrics dict)."""
    from pyadapt.metrics import run_metrics
    from pyadapt.sim.simulate import simulate

    if backend not in ("python", "c"):
        raise ExperimentError(exp.source, "backend", f"expected 'python' or 'c', got {backend!r}")
    if backend == "c" and exp.mode != "sampled":
        raise ExperimentError(exp.source, "mode", "the C backend runs the sampled mode only")
    if backend == "c" and not c_supported(exp):
        raise ExperimentError(exp.source, "controller", "the C core implements the output-feedback "
                              "lee-khalil, craig and ekf controllers (baselines run in Python)")
    model = exp.model()
    controller = exp.make_controller(model)
    trajectory = make_trajectory(exp.trajectory, model.n)
    result = simulate(model, controller, trajectory, exp.make_sensor(), exp.sim_config(log_every),
                      progress=progress, backend=backend, theta_switch=exp.plant_switch(model))
    metrics = run_metrics(result, model)
    if exp.payload is not None:
        from pyadapt.sim.payload import payload_metrics
        metrics["payload"] = payload_metrics(result, exp.payload_spec(), model)
    return result, metrics


def write_outputs(outdir, exp: Experiment, result, metrics, figures=True):
    """metrics.json, timeseries.npz and the PNG figures of one run."""
    import json

    import numpy as np

    from pyadapt.studies.plots import run_figures

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"experiment": {k: v for k, v in dataclasses.asdict(exp).items()}, **metrics}
    (out / "metrics.json").write_text(json.dumps(meta, indent=2) + "\n")
    arrays = {"t": result.t, "q": result.q, "qd": result.qd, "q_des": result.q_des,
              "qd_des": result.qd_des, "error": result.error, "torque": result.torque,
              "theta_hat": result.theta_hat}
    arrays.update({f"est_{k}": v for k, v in result.estimates.items()})
    np.savez_compressed(out / "timeseries.npz", **arrays)
    if figures:
        run_figures(result, exp.model(), out, title=f"({exp.controller}, {exp.mode})")
    return out
