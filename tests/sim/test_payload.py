"""Payload scenarios (pyadapt.sim.payload, [payload] in experiment files): the change of theta
against independent constructions (Pinocchio's point-mass inertia, a spec whose link already
carries the payload, Pinocchio's RNEA on the UR5 URDF), Python == C with the plant switching
mid-run, the experiment-file validation and the metrics."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

import modelgen
from pyadapt.studies.experiment import ExperimentError, load_experiment
from pyadapt.sim.measurement import PositionSensor
from pyadapt.model import RobotModel, load_robot
from pyadapt.sim.payload import (Payload, PayloadError, payload_delta, payload_metrics,
                             point_mass_parameters, switch_step)
from pyadapt.sim.simulate import SimConfig, simulate
from pyadapt.trajectories import make_trajectory

REPO = Path(__file__).resolve().parents[2]
MASS, OFFSET = 1.7, np.array([0.03, -0.02, 0.05])

# a spatial 3R arm from a standard DH table (links off the joint axes, so every standard
# quantity of the last body moves the dynamics); inertia about the COM: ixx iyy izz ixy ixz iyz
LINKS = [dict(a=0.3, d=0.2, alpha=1.5707963267948966, mass=2.0, com=[-0.15, 0.01, 0.02],
              inertia=[0.01, 0.02, 0.025, 0.001, 0.0, 0.002]),
         dict(a=0.25, alpha=0.4, mass=1.5, com=[-0.12, 0.0, 0.01],
              inertia=[0.004, 0.012, 0.014, 0.0, 0.001, 0.0]),
         dict(a=0.1, d=0.05, mass=0.8, com=[-0.04, 0.01, 0.02],
              inertia=[0.002, 0.003, 0.004, 0.0002, 0.0001, 0.0003])]


def _spec(tmp_path, name, parameters, links=LINKS):
    rows = []
    for link in links:
        rows.append("[[model.links]]\n" + "\n".join(f"{k} = {v!r}" for k, v in link.items()))
    text = (f'name = "{name}"\njoints = ["q1", "q2", "q3"]\n[model]\nkind = "serial"\n'
            f'convention = "dh"\ngravity = [0.0, 0.0, -9.81]\nparameters = {parameters}\n'
            f"initial = 1.2\nbounds = 2.0\n\n" + "\n\n".join(rows) + "\n")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return RobotModel(modelgen.derive(modelgen.load_spec(path)))


def _with_payload(link, mass, offset):
    """The DH link data of a body that already carries the point mass (Pinocchio adds them)."""
    ixx, iyy, izz, ixy, ixz, iyz = link["inertia"]
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    total = pin.Inertia(link["mass"], np.array(link["com"]), inertia) \
        + pin.Inertia(mass, np.asarray(offset, float), np.zeros((3, 3)))
    I = total.inertia
    return dict(link, mass=float(total.mass), com=[float(v) for v in total.lever],
                inertia=[float(v) for v in (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2],
                                            I[1, 2])])


def _states(n, count=8, seed=3):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield rng.uniform(-np.pi, np.pi, n), rng.normal(0, 1.5, n), rng.normal(0, 2, n)


def _close(a, b, rel=1e-9):
    assert np.abs(a - b).max() <= rel * max(1.0, np.abs(b).max()), np.abs(a - b).max()


def test_point_mass_is_pinocchios_in_our_slot_order():
    # Pinocchio's dynamic parameters: m, mc_x, mc_y, mc_z, Ixx, Ixy, Iyy, Ixz, Iyz, Izz (origin)
    pi = pin.Inertia(MASS, OFFSET, np.zeros((3, 3))).toDynamicParameters()
    np.testing.assert_allclose(point_mass_parameters(MASS, OFFSET), pi, rtol=0, atol=1e-15)
    from modelgen.chain import STANDARD_NAMES
    assert STANDARD_NAMES == ("m", "mx", "my", "mz", "ixx", "ixy", "iyy", "ixz", "iyz", "izz")


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("payload")
    loaded = _with_payload(LINKS[2], MASS, OFFSET)
    return {"standard": _spec(tmp, "pl_std", '"standard"'),
            "base": _spec(tmp, "pl_base", '"base"'),
            "loaded": _spec(tmp, "pl_loaded", '"standard"', LINKS[:2] + [loaded])}


def test_standard_delta_is_the_sum_of_inertias(models):
    std, loaded = models["standard"], models["loaded"]
    delta = payload_delta(std, "q3", MASS, OFFSET)
    assert np.count_nonzero(delta[:20]) == 0           # the first two bodies are untouched
    # the new standard parameters of body 3 are those of the spec whose link carries it
    _close(std.theta_true + delta, loaded.theta_true, 1e-12)
    # and the standard parameters are linear in the body's inertia: Pinocchio's sum
    pset = std.spec.parameter_set
    body = pin.Inertia.FromDynamicParameters(np.array(pset.chain.bodies[2].pi))
    total = body + pin.Inertia(MASS, OFFSET, np.zeros((3, 3)))
    _close(std.theta_true[20:] + delta[20:], total.toDynamicParameters(), 1e-12)


def test_physical_is_the_standard_layout(models, tmp_path):
    phys = _spec(tmp_path, "pl_phys", '"physical"')
    assert phys.spec.parameter_set.mode == "physical"
    _close(payload_delta(phys, "q3", MASS, OFFSET),
           payload_delta(models["standard"], "q3", MASS, OFFSET), 0.0)
    k = phys.parameter_names.index("q3_m")
    th = np.tile(phys.theta_true, (2, 1))
    th[-1, k] += 0.5
    out = payload_metrics(_result([0.0, 0.01], [0.0, 0.0], th),
                          Payload("q3", 1.7, (0.0, 0.0, 0.0), 0.01), phys)
    assert out["estimated_payload_mass"] == pytest.approx(0.5)


def test_base_delta_gives_the_inverse_dynamics_of_the_loaded_robot(models):
    base, loaded = models["base"], models["loaded"]
    delta = payload_delta(base, "q3", MASS, OFFSET)
    assert len(delta) == base.p < 30 and np.any(delta)
    theta = base.theta_true + delta
    for q, qd, qdd in _states(3):
        tau = base.regressor(q, qd, qd, qdd) @ theta            # the plant torque Y (theta + d)
        _close(tau, loaded.inverse_dynamics(q, qd, qdd))
        _close(base.inverse_dynamics(q, qd, qdd, theta), tau)   # M, C, G at theta + delta
    assert np.all(payload_delta(base, "q3", 0.0, OFFSET) == 0)


def test_ur5_delta_against_pinocchio_rnea():
    """Base parameters of a URDF: Y (theta + delta) is Pinocchio's RNEA of the URDF with the
    point mass added to the last joint's body (frames: the URDF child link frame)."""
    model = load_robot("ur5")
    delta = payload_delta(model, "wrist_3_joint", 2.0, [0.0, 0.0, 0.05])
    pm = pin.buildModelFromUrdf(str(REPO / "robots" / "urdf" / "ur5_robot.urdf"))
    assert list(pm.names)[1:] == model.joints
    data = pm.createData()
    plain = [pin.rnea(pm, data, q, qd, qdd).copy() for q, qd, qdd in _states(6, 4)]
    pm.inertias[6] = pm.inertias[6] + pin.Inertia(2.0, np.array([0.0, 0.0, 0.05]),
                                                  np.zeros((3, 3)))
    for (q, qd, qdd), tau0 in zip(_states(6, 4), plain):
        Y = model.regressor(q, qd, qd, qdd)
        _close(Y @ model.theta_true, tau0, 1e-8)
        _close(Y @ (model.theta_true + delta), pin.rnea(pm, data, q, qd, qdd), 1e-8)


def test_list_mode_needs_the_changed_slots(tmp_path):
    listed = _spec(tmp_path, "pl_list", '["q3_m", "q2_izz"]')
    delta = payload_delta(listed, "q3", 2.0, [0.0, 0.0, 0.0])   # only q3_m changes
    np.testing.assert_array_equal(delta, [2.0, 0.0])
    with pytest.raises(PayloadError, match="q3_mx"):
        payload_delta(listed, "q3", 2.0, [0.1, 0.0, 0.0])
    with pytest.raises(PayloadError, match="no joint 'wrist'"):
        payload_delta(listed, "wrist", 2.0, [0.0, 0.0, 0.0])


def test_custom_kinds_have_no_mapping():
    with pytest.raises(PayloadError, match="symbolic"):
        payload_delta(load_robot("planar2"), "q2", 1.0, [0.0, 0.0, 0.0])


def test_switch_step():
    assert switch_step(10.0, 0.002) == 5000 and switch_step(0.0, 1e-3) == 0
    assert switch_step(0.0105, 1e-3) == 11 and switch_step(0.3, 0.1) == 3


@pytest.mark.parametrize("controller", ["craig", "ekf"])
def test_python_equals_c_with_a_payload(controller):
    exp = load_experiment(REPO / "experiments" / f"arm3_{controller}.toml")
    model = exp.model()
    delta = payload_delta(model, "q3", 1.5, [-0.1, 0.0, 0.02])
    switch = (150, model.theta_true + delta)
    cfg = SimConfig(Ts=exp.Ts, duration=300 * exp.Ts)
    traj = make_trajectory(exp.trajectory, model.n)
    runs = [simulate(model, exp.make_controller(model), traj, PositionSensor("quantize", bits=16),
                     cfg, backend=backend, theta_switch=switch) for backend in ("python", "c")]
    plain = simulate(model, exp.make_controller(model), traj, PositionSensor("quantize", bits=16),
                     cfg, backend="c")
    py, c = runs
    assert len(py.t) == len(c.t) == 300 and not py.diverged
    np.testing.assert_array_equal(py.status, c.status)
    for a, b in ((py.q, c.q), (py.qd, c.qd), (py.torque, c.torque), (py.theta_hat, c.theta_hat)):
        assert np.all(np.abs(a - b) <= 1e-9 * np.maximum(1.0, np.abs(a))), np.abs(a - b).max()
    # the plant changes at sample 150 and not before (q at t_150 is still the same)
    np.testing.assert_array_equal(plain.q[:151], c.q[:151])
    assert np.abs(plain.q[160:] - c.q[160:]).max() > 1e-6


def _result(t, err, theta_hat=None, diverged=False, Ts=0.01):
    err = np.asarray(err, float)[:, None]
    return SimpleNamespace(t=np.asarray(t), error=err, Ts=Ts, diverged=diverged,
                           theta_hat=np.zeros((len(t), 1)) if theta_hat is None else theta_hat)


def test_recovery_time_definition():
    model = SimpleNamespace(spec=SimpleNamespace(), theta_true=np.zeros(1))
    t = np.arange(0, 10, 0.01)
    err = np.where(t < 5, 0.01, 0.01)
    err = np.where((t >= 5) & (t < 6), 0.1, err)          # a 1 s excursion after the payload
    pay = Payload("q1", 1.0, (0.0, 0.0, 0.0), 5.0)
    out = payload_metrics(_result(t, err), pay, model)
    assert out["pre_payload_error"] == pytest.approx(0.01)
    assert out["peak_error_after_payload"] == pytest.approx(0.1)
    # back within 2 x 0.01 at 6 s; the 0.5 s running max holds the excursion for 0.5 s more
    assert out["payload_recovery_time"] == pytest.approx(1.49)   # last 0.1 at 5.99 s + 0.5 s
    assert out["estimated_payload_mass"] is None
    # never leaves the band: 0; stays out (a late excursion to the end): None
    assert payload_metrics(_result(t, np.full_like(t, 0.01)), pay, model)[
        "payload_recovery_time"] == 0.0
    late = np.where(t >= 9.8, 0.1, 0.01)
    assert payload_metrics(_result(t, late), pay, model)["payload_recovery_time"] is None
    assert payload_metrics(_result(t, err, diverged=True), pay, model)[
        "payload_recovery_time"] is None


def test_estimated_payload_mass_in_standard_mode(models):
    std = models["standard"]
    k = std.parameter_names.index("q3_m")
    th = np.tile(std.theta_true, (3, 1))
    th[-1, k] += 1.25
    out = payload_metrics(_result([0.0, 0.01, 0.02], [0.0, 0.0, 0.0], th), Payload(
        "q3", 1.7, (0.0, 0.0, 0.0), 0.01), std)
    assert out["estimated_payload_mass"] == pytest.approx(1.25)
    base = models["base"]
    out = payload_metrics(_result([0.0, 0.01], [0.0, 0.0], np.tile(base.theta_true, (2, 1))),
                          Payload("q3", 1.7, (0.0, 0.0, 0.0), 0.01), base)
    assert out["estimated_payload_mass"] is None


def _experiment(tmp_path, payload, base="arm3_craig.toml", name="pay.toml", duration=1.0):
    text = (REPO / "experiments" / base).read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith("duration")]
    path = tmp_path / name
    path.write_text(f"duration = {duration}\n" + "\n".join(lines) + "\n\n[payload]\n" + payload)
    return path


GOOD = 'link = "q3"\nmass = 2.0\noffset = [0.0, 0.0, 0.05]\ntime = 0.5\n'


@pytest.mark.parametrize("payload,key,what", [
    ('link = "q9"\nmass = 2.0\ntime = 0.5\n', "payload.link", "no joint 'q9'"),
    ('link = 3\nmass = 2.0\ntime = 0.5\n', "payload.link", "joint name"),
    ('link = "q3"\nmass = -1.0\ntime = 0.5\n', "payload.mass", "negative"),
    ('link = "q3"\nmass = nan\ntime = 0.5\n', "payload.mass", "finite"),
    ('link = "q3"\nmass = 1.0\ntime = 1.5\n', "payload.time", "duration"),
    ('link = "q3"\nmass = 1.0\ntime = -0.1\n', "payload.time", "[0, duration"),
    ('link = "q3"\nmass = 1.0\ntime = inf\n', "payload.time", "finite"),
    ('link = "q3"\nmass = 1.0\ntime = 0.5\noffset = [0.0, 0.1]\n', "payload.offset", "three"),
    ('link = "q3"\nmass = 1.0\ntime = 0.5\noffset = [0.0, "x", 0.1]\n', "payload.offset",
     "finite"),
    ('link = "q3"\ntime = 0.5\n', "payload.mass", "missing"),
    ('link = "q3"\nmass = 1.0\ntime = 0.5\nmas = 1\n', "payload.mas", "unknown key"),
])
def test_bad_payload_names_the_key(tmp_path, payload, key, what):
    path = _experiment(tmp_path, payload)
    with pytest.raises(ExperimentError) as err:
        load_experiment(path)
    assert str(err.value).startswith(f"{path}: {key}: ") and what in str(err.value)


def test_custom_robot_rejects_a_payload(tmp_path):
    path = _experiment(tmp_path, 'link = "q2"\nmass = 1.0\ntime = 0.5\n', "planar2_craig.toml")
    with pytest.raises(ExperimentError, match=r": payload: robot 'planar2' is of kind"):
        load_experiment(path)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "pyadapt.cli", *args], capture_output=True,
                          text=True)


def test_cli_exit_2_and_nothing_written(tmp_path):
    path = _experiment(tmp_path, 'link = "q3"\nmass = -2.0\ntime = 0.5\n')
    proc = _cli("simulate", str(path), "--out", str(tmp_path / "out"), "--no-progress")
    assert proc.returncode == 2 and f"{path}: payload.mass" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_cli_metrics_report_the_payload(tmp_path):
    path = _experiment(tmp_path, GOOD, duration=1.5)
    out = tmp_path / "out"
    proc = _cli("simulate", str(path), "--out", str(out), "--backend", "c", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    block = metrics["payload"]
    assert (block["link"], block["mass"], block["time"]) == ("q3", 2.0, 0.5)
    assert block["offset"] == [0.0, 0.0, 0.05]
    assert block["pre_payload_error"] > 0 and block["peak_error_after_payload"] > 0
    assert "payload_recovery_time" in block and block["estimated_payload_mass"] is None
    assert metrics["experiment"]["payload"]["link"] == "q3"


def test_runner_honours_the_payload(tmp_path):
    from pyadapt.studies.runner import experiment_to_dict, run_closed_loop
    exp = load_experiment(_experiment(tmp_path, GOOD, duration=1.0))
    plain = dataclasses.replace(exp, payload=None)
    with_p, without = (run_closed_loop({"experiment": experiment_to_dict(e)})
                       for e in (exp, plain))
    assert with_p["rms_error"] != without["rms_error"]
