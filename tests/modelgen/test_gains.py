"""Model-based starting gains: the rules, the generated C initialisers, `pyadapt gains`."""
import math
import tomllib

import numpy as np
import pytest

from conftest import BUNDLED
from modelgen.errors import SpecError
from modelgen.gains import LK_RATE_TS, joint_ranges, parameter_scale
from modelgen.specs import load_spec
from pyadapt.cli import main
from pyadapt.controllers.base import parameter_scale as controller_scale
from pyadapt.studies.experiment import load_experiment
from pyadapt.studies.gains import robot_gains
from pyadapt.native.bindings import _c_config, load_model_lib
from pyadapt.studies.runner import experiment_to_dict, run_closed_loop

FAST = ["carleton", "planar2", "arm3", "scara4"]


@pytest.mark.parametrize("robot", BUNDLED)
def test_rules_hold_their_stated_conditions(robot):
    model, gs = robot_gains(robot)
    n, Ts, sigma = model.n, gs.Ts, 2 * math.pi / 2 ** gs.encoder_bits / math.sqrt(12)
    lk, cr, ekf = gs.lk, gs.craig, gs.ekf
    assert lk["epsilon"] >= Ts                                   # inside RK4's region
    assert np.all(0 < cr["psi"]) and np.all(cr["psi"] < cr["kv"])   # SPR
    # Craig/EKF gains critically damped; observer at least 5x the loop, inside RK4's region
    w = np.sqrt(cr["kp"])
    assert np.allclose(cr["kv"], 2 * w, rtol=1e-3)
    assert np.all(cr["K1"] >= 5 * w * (1 - 1e-3)) and np.all(cr["K1"] * Ts <= 1 + 1e-9)
    assert np.allclose(cr["K2"], cr["K1"] ** 2, rtol=1e-3)
    # R is at least the quantisation variance as an intensity
    assert np.all(ekf["R"] >= sigma ** 2 * Ts * (1 - 1e-3))
    # Lee-Khalil's observer torque-feedback rate inside the bound, at independent samples
    from modelgen.gains import numeric_model
    Mf, _ = numeric_model(model.deriv)
    rng = np.random.default_rng(123)
    R = joint_ranges(model.spec)
    worst = max(np.max(np.real(np.linalg.eigvals(np.linalg.solve(
        Mf(rng.uniform(R[:, 0], R[:, 1]), gs.theta0), np.diag(lk["kv"]))))) for _ in range(100))
    assert worst * Ts <= 1.5 * LK_RATE_TS
    # per-parameter scaling: the same as the controllers'
    assert np.allclose(parameter_scale(gs.theta0), controller_scale(gs.theta0, True))
    assert lk["gamma"] > 0 and cr["gamma"] > 0 and len(lk["kp"]) == n


@pytest.mark.parametrize("robot", BUNDLED)
def test_c_defaults_equal_the_experiment_file_numbers(robot, tmp_path):
    """<name>_<ctrl>_default_config() (generated C) == the config pyadapt builds from the
    `pyadapt gains` experiment file, field by field, every field of the struct."""
    ffi, lib = load_model_lib(robot)
    for controller, kind in (("lee-khalil", "lk"), ("craig", "craig"), ("ekf", "ekf")):
        out = tmp_path / f"{robot}_{kind}.toml"
        assert main(["gains", robot, "--controller", controller, "--out", str(out)]) == 0
        exp = load_experiment(out)
        model = exp.model()
        ctl = exp.make_controller(model)
        _, want = _c_config(ffi, robot, ctl, exp.Ts, model.torque_limit)
        got = ffi.new(f"{robot}_{kind}_config *")
        getattr(lib, f"{robot}_{kind}_default_config")(got)
        for name, fld in ffi.typeof(got[0]).fields:
            a, b = getattr(got, name), getattr(want, name)
            if fld.type.kind == "array":
                a, b = np.array(list(a), float), np.array(list(b), float)
            assert np.allclose(a, b, rtol=1e-12, atol=0), (robot, kind, name, a, b)
        assert getattr(lib, f"{robot}_{kind}_init")(ffi.new(f"{robot}_{kind} *"), got) == 0


@pytest.mark.parametrize("robot", FAST)
def test_model_based_gains_run_30_s_in_c(robot, tmp_path):
    for controller in ("lee-khalil", "craig", "ekf"):
        out = tmp_path / f"{controller}.toml"
        assert main(["gains", robot, "--controller", controller, "--out", str(out)]) == 0
        res = run_closed_loop({"experiment": experiment_to_dict(load_experiment(out))})
        assert not res["diverged"] and res["status_events"] == 0, (controller, res)
        # a sanity bound on tracking (the SO-101's EKF with 12-bit encoders: 0.067 rad)
        assert res["duration"] == 30.0 and res["rms_error"] < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("robot", [r for r in BUNDLED if r not in FAST])
def test_model_based_gains_run_30_s_in_c_big_robots(robot, tmp_path):
    test_model_based_gains_run_30_s_in_c(robot, tmp_path)


def test_gains_cli_prints_and_writes_a_runnable_file(tmp_path, capsys):
    out = tmp_path / "g" / "arm3_craig.toml"
    assert main(["gains", "arm3", "--controller", "craig", "--out", str(out),
                 "--duration", "2"]) == 0
    text = capsys.readouterr().out
    assert "craig: gamma = " in text and "psi = " in text and str(out) in text
    data = tomllib.loads(out.read_text())
    assert data["params"]["kv"] and data["duration"] == 2.0 and data["Ts"] == 0.002
    assert main(["simulate", str(out), "--backend", "c", "--out", str(tmp_path / "sim"),
                 "--no-progress"]) == 0
    # a spec path: the file refers to it relative to itself
    spec = tmp_path / "copy.toml"
    spec.write_text((load_spec_path("scara4")).read_text())
    assert main(["gains", str(spec), "--controller", "ekf", "--out",
                 str(tmp_path / "e" / "x.toml")]) == 0
    assert tomllib.loads((tmp_path / "e" / "x.toml").read_text())["robot"] == "../copy.toml"


def load_spec_path(name):
    from pyadapt.model import ROBOTS_DIR
    return ROBOTS_DIR / f"{name}.toml"


def test_gains_cli_bad_input_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "x.toml"
    assert main(["gains", "nosuchrobot", "--controller", "craig", "--out", str(out)]) == 2
    assert "nosuchrobot" in capsys.readouterr().err
    assert main(["gains", str(tmp_path / "missing.toml")]) == 2
    assert main(["gains", "arm3", "--out", str(out)]) == 2       # --out needs --controller
    assert "--controller" in capsys.readouterr().err
    assert not out.exists()


SPEC = """name = "tiny"
joints = ["q1"]
[model]
kind = "mass-matrix"
mass_matrix = [["theta1"]]
potential = "0"
[parameters.theta1]
true = 1.0
initial = 1.2
bounds = [0.1, 5.0]
"""


@pytest.mark.parametrize("extra,key", [
    ("[sensors]\nTs = -1.0\n", "sensors.Ts"),
    ("[sensors]\nencoder_bits = 40\n", "sensors.encoder_bits"),
    ("[sensors]\nrate = 1\n", "sensors.rate"),
    ("[limits]\nposition = [[1.0, 0.0]]\n", "limits.position[0]"),
    ("[limits]\nposition = [1.0]\n", "limits.position[0]"),
    ("[limits]\nposition = [[0.0, 1.0], [0.0, 1.0]]\n", "limits.position"),
])
def test_bad_sensors_and_position_limits_name_the_key(tmp_path, extra, key):
    path = tmp_path / "tiny.toml"
    path.write_text(SPEC + extra)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert key in str(info.value) and "tiny.toml" in str(info.value)


def test_sensors_and_ranges_reach_the_rules(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(SPEC + "[sensors]\nTs = 0.004\nencoder_bits = 10\n"
                    "[limits]\ntorque = [5.0]\nposition = [[-0.5, 1.5]]\n")
    spec = load_spec(path)
    assert spec.sensors.Ts == 0.004 and spec.sensors.encoder_bits == 10
    assert joint_ranges(spec).tolist() == [[-0.5, 1.5]]
    _, gs = robot_gains(str(path))
    sigma = 2 * math.pi / 1024 / math.sqrt(12)
    # one joint, M = theta0 = 1.2: the noise bound sqrt(RHO tau / (10 m sigma)) is below the
    # sampling bound 1 / (25 Ts) = 10 rad/s here
    w = min(10.0, math.sqrt(0.02 * 5.0 / (10 * 1.2 * sigma)))
    assert gs.craig["kp"][0] == pytest.approx(w ** 2, rel=1e-3)
    assert gs.Ts == 0.004 and gs.lk["epsilon"] >= 0.004
