"""pyadapt CLI: simulate and reproduce --quick, bad input handling."""
import dataclasses
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

REPO = Path(__file__).resolve().parents[2]


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pyadapt.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_help():
    for args in ([], ["simulate"], ["reproduce"]):
        proc = run(*args, "--help")
        assert proc.returncode == 0 and "usage" in proc.stdout


def test_bundled_experiments_are_valid():
    from pyadapt.studies.experiment import load_experiment
    files = sorted((REPO / "experiments").glob("*.toml"))
    assert len(files) >= 4
    for f in files:
        exp = load_experiment(f)
        assert exp.controller in ("lee-khalil", "craig", "ekf", "computed-torque")


def test_simulate_writes_metrics_series_and_figures(tmp_path):
    text = (REPO / "experiments" / "planar2_craig.toml").read_text().replace(
        "duration = 60.0", "duration = 2.0")
    exp = tmp_path / "short.toml"
    exp.write_text(text)
    out = tmp_path / "out"
    proc = run("simulate", str(exp), "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics["peak_error"]) == 2 and metrics["diverged"] is False
    assert 0 < metrics["peak_error"][0] < 0.2
    series = np.load(out / "timeseries.npz")
    assert series["t"].shape == (2000,) and series["torque"].shape == (2000, 2)
    np.testing.assert_allclose(series["error"], series["q"] - series["q_des"])
    for fig in ("tracking", "tracking_error", "parameters", "torque", "observer_error"):
        assert (out / f"{fig}.png").stat().st_size > 5000


def test_simulate_discrete_integrator_on_the_c_backend(tmp_path):
    """integrator = "discrete" runs in the C core and tracks like the RK4 form."""
    peaks = {}
    for integ in ("rk4", "discrete"):
        text = (REPO / "experiments" / "planar2_craig.toml").read_text().replace(
            "duration = 60.0", "duration = 12.0").replace(
            'mode = "sampled"', f'mode = "sampled"\nintegrator = "{integ}"')
        exp = tmp_path / f"{integ}.toml"
        exp.write_text(text)
        out = tmp_path / integ
        proc = run("simulate", str(exp), "--backend", "c", "--out", str(out), "--no-progress")
        assert proc.returncode == 0, proc.stderr
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["experiment"]["integrator"] == integ and not metrics["diverged"]
        peaks[integ] = np.array(metrics["peak_error"])
    assert np.all(np.abs(peaks["discrete"] - peaks["rk4"]) <= 0.1 * peaks["rk4"]), peaks


@pytest.mark.parametrize("edit,fragment", [
    (("controller = \"craig\"", "controller = \"pid\""), "controller"),
    (("gamma = 1.0", "gama = 1.0"), "params.gama"),
    (("mode = \"sampled\"", "mode = \"fast\""), "mode"),
    (("kind = \"square\"", "kind = \"triangle\""), "trajectory"),
    (("kind = \"uniform\"", "kind = \"gaussian\""), "noise"),
    (("robot = \"planar2\"", "robot = \"nope\""), "robot"),
    (("duration = 60.0", "duration = -1.0"), "duration"),
    (("Ts = 0.001", "Ts = \"fast\""), "Ts"),
    (("delta = 0.1", "delta = 0.0"), "params.delta"),
    (("gamma = 1.0", "gamma = \"x\""), "params.gamma"),
    (("gamma = 1.0", "gamma = -1.0"), "params.gamma"),
    (("bits = 12", "bits = 12\nbitz = 3"), "noise.bitz"),
    (("controller = \"craig\"", "controller = [\"craig\"]"), "controller"),
    (("duration = 60.0", "duration = 0.0001"), "duration"),
    (("seed = 1", "seed = -1"), "seed"),
    (("kv = 4.0", "kd = 4.0"), "params.kd: renamed to kv"),
    (("mode = \"sampled\"", "mode = \"sampled\"\nintegrator = \"euler\""),
     "integrator: expected one of 'rk4', 'discrete'"),
    (("mode = \"sampled\"", "mode = \"continuous\"\nintegrator = \"discrete\""),
     "integrator: 'discrete' applies to the sampled mode"),
    (("gamma = 1.0", "gamma = 1.0\nintegrator = \"discrete\""), "params.integrator"),
    (("gamma = 1.0", "gamma = 1.0\nreinit_after = 2.5"), "params.reinit_after: expected an integer"),
    (("gamma = 1.0", "gamma = 1.0\nreinit_after = 0"),
     "params.reinit_after: reinit_after must be an integer >= 1"),
])
def test_bad_experiment_exit_2_and_nothing_written(tmp_path, edit, fragment, capsys):
    from pyadapt.cli import main   # in-process; the tests around it go through `python -m`
    text = (REPO / "experiments" / "planar2_craig.toml").read_text()
    assert edit[0] in text
    exp = tmp_path / "bad.toml"
    exp.write_text(text.replace(edit[0], edit[1]))
    out = tmp_path / "out"
    code, _, stderr = run_cli(capsys, main, "simulate", exp, "--out", out)
    assert code == 2
    assert str(exp) in stderr and fragment in stderr
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("name", ["planar2_lee_khalil", "planar2_craig", "planar2_ekf"])
def test_old_velocity_gain_name_kd_is_refused(tmp_path, name):
    """kd was renamed to kv (the C structs' name): an old file, tune folder or Python config
    names the key and its new name instead of running or failing generically."""
    from pyadapt.studies.experiment import ExperimentError, load_experiment
    from pyadapt.studies.labgains import load_tuned

    text = (REPO / "experiments" / f"{name}.toml").read_text()
    assert "\nkv = " in text and "kd" not in text
    old = tmp_path / "old.toml"
    old.write_text(text.replace("\nkv = ", "\nkd = "))
    with pytest.raises(ExperimentError, match=f"^{re.escape(str(old))}: params.kd: renamed to kv$"):
        load_experiment(old)
    folder = tmp_path / "tuned"
    folder.mkdir()
    (folder / "best.toml").write_text(old.read_text())
    with pytest.raises(ExperimentError, match="best.toml: params.kd: renamed to kv$"):
        load_tuned([folder])


def test_python_configs_refuse_kd():
    from pyadapt.controllers.baselines import ComputedTorqueConfig
    from pyadapt.controllers.craig import CraigConfig
    from pyadapt.controllers.ekf import EKFConfig
    from pyadapt.controllers.lee_khalil import LeeKhalilConfig

    for cls in (LeeKhalilConfig, CraigConfig, EKFConfig, ComputedTorqueConfig):
        assert cls(kv=3.0).kv == 3.0
        with pytest.raises(TypeError, match=f"{cls.__name__}.kd: renamed to kv"):
            cls(kd=3.0)
        assert "kd" not in {f.name for f in dataclasses.fields(cls)}


def test_c_backend_refuses_python_only_baselines(tmp_path):
    exp = tmp_path / "ct.toml"
    exp.write_text('robot = "planar2"\ncontroller = "computed-torque"\nduration = 0.1\n')
    proc = run("simulate", str(exp), "--backend", "c", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "controller" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_missing_experiment_file(tmp_path):
    proc = run("simulate", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "file not found" in proc.stderr


@pytest.mark.slow   # the paper study, quick form: minutes
def test_reproduce_quick(tmp_path):
    out = tmp_path / "rep"
    proc = run("reproduce", "--quick", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    results = json.loads((out / "results.json").read_text())
    cases = results["cases"]
    assert len(cases) == 8
    # the summary line counts the cases and the runs the progress bar counted (twins included)
    assert results["runs"] == len(cases)     # quick: every noisy case has its clean twin
    assert "8 cases (8 paper cases) from 8 runs in" in proc.stdout
    keys = {"id", "controller", "gamma", "noise", "mode", "peak_error", "paper_peak_error",
            "paper_diverged", "diverged", "final_theta", "torque_noise_rms"}
    for c in cases:
        assert keys <= set(c)
        assert c["controller"] in ("lee-khalil", "craig", "ekf")
        assert c["mode"] == "sampled"
    by = {c["id"]: c for c in cases}
    craig = by["craig-g1-clean-sampled"]
    assert craig["paper_peak_error"] == [0.2115, 0.1676]
    # quick runs reach the first falling edge, where the paper's peaks occur
    assert craig["peak_error"][0] == pytest.approx(0.2115, rel=0.15)
    assert by["lee-khalil-g50-noise-sampled"]["paper_diverged"] is True
    noisy = {c["controller"]: np.mean(c["torque_noise_rms"]) for c in cases
             if c["noise"] != "none" and c["gamma"] in (1.0, None)}
    assert noisy["lee-khalil"] > 10 * noisy["craig"] > 10 * noisy["ekf"]
    report = (out / "report.md").read_text()
    assert "paper vs ours" in report and "qualitative claims" in report
    assert (out / "figures" / "overlay_link1.png").exists()


@pytest.mark.slow   # the paper study twice
def test_reproduce_quick_c_backend_gives_the_same_table(tmp_path):
    tables = {}
    for backend in ("python", "c"):
        out = tmp_path / backend
        proc = run("reproduce", "--quick", "--backend", backend, "--out", str(out),
                   "--no-progress")
        assert proc.returncode == 0, proc.stderr
        tables[backend] = {c["id"]: c for c in
                           json.loads((out / "results.json").read_text())["cases"]}
    assert tables["python"].keys() == tables["c"].keys()
    for cid, ref in tables["python"].items():
        got = tables["c"][cid]
        assert got["diverged"] == ref["diverged"]
        for key in ("peak_error", "final_theta", "torque_noise_rms"):
            np.testing.assert_allclose(got[key], ref[key], rtol=1e-9, atol=1e-12)


@pytest.mark.slow   # derives, builds and times a robot
def test_bench_runs_a_spec_outside_the_checkout(tmp_path):
    """`pyadapt bench --robot SPEC`: a robot of no bundled experiment runs its model-based gains
    in C (double and float) and in Python; a name that is neither bundled nor a file: exit 2
    naming --robot."""
    spec = tmp_path / "rrpr.toml"
    spec.write_text((REPO / "tests" / "fixtures" / "scara_rrpr.toml").read_text())
    proc = run("bench", "--robot", str(spec), "--steps", "1000", "--python-seconds", "0.02",
               "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    steps = result["steps"]
    assert sorted((s["controller"], s["real"], s["integrator"]) for s in steps) == sorted(
        (c, r, i) for c in ("lee-khalil", "craig", "ekf") for r in ("double", "float")
        for i in ("rk4", "discrete"))
    assert all(s["samples"] == 1000 and 0 < s["median_ns"] <= s["max_ns"] for s in steps)
    loops = result["closed_loop"]
    assert len(loops) == 3 and all(c["seconds_c"] > 0 and c["seconds_python"] > 0 for c in loops)
    acc = result["integrator_accuracy"]
    assert [a["controller"] for a in acc] == ["lee-khalil", "craig", "ekf"]
    assert all(a["diverged"] == {"rk4": False, "discrete": False} for a in acc), acc
    assert all(0 < a["torque_diff_rms_rel"] < 0.5 and len(a["peak_error_discrete"]) == 4
               for a in acc), acc
    assert result["ops"][str(spec)]
    proc = run("bench", "--robot", "no_such_robot", "--steps", "1000")
    assert proc.returncode == 2 and "--robot" in proc.stderr and proc.stdout == ""


def test_bench_baseline_times_a_commit_s_steps_beside_the_checkout_s():
    """`pyadapt bench --baseline REV`: the commit's csrc/ and generated/<robot>/ built beside the
    checkout's, the same driver, alternating runs; HEAD against the checkout (planar2): every
    step returns PA_OK in both, and the ratio of the medians is a ratio of positive times; with
    --controller and --integrator any step. A revision that is not a commit, a robot without
    generated code, or --controller/--integrator without --baseline: exit 2 naming the flag."""
    from pyadapt.studies.baseline import run_baseline

    result = run_baseline("HEAD", robots=("planar2",), repeats=2, progress=False)
    assert result["baseline"] == "HEAD"
    assert [(r["robot"], r["controller"]) for r in result["rows"]] == [
        ("planar2", "lee-khalil"), ("planar2", "craig")]
    for r in result["rows"]:
        assert r["statuses"] == {"baseline": 0, "now": 0}
        assert 0 < r["baseline_us_spread"][0] <= r["baseline_us_median"] <= r["baseline_us_spread"][1]
        assert r["ratio"] == pytest.approx(r["now_us_median"] / r["baseline_us_median"])
        assert isinstance(r["same_torques"], bool)
        if shutil.which("valgrind"):                   # instructions per step, by callgrind
            assert r["baseline_instructions"] > 100 and r["now_instructions"] > 100
            assert r["instruction_ratio"] == pytest.approx(
                r["now_instructions"] / r["baseline_instructions"])
    # any controller and integrator: the discrete EKF, the same torques as HEAD's
    (row,) = run_baseline("HEAD", robots=("planar2",), controllers=("ekf",),
                          integrator="discrete", repeats=1, progress=False)["rows"]
    assert (row["controller"], row["integrator"], row["statuses"]) == (
        "ekf", "discrete", {"baseline": 0, "now": 0})
    for flag in (("--integrator", "discrete"), ("--integrator", "rk4"), ("--controller", "ekf")):
        proc = run("bench", *flag, "--steps", "1000")
        assert proc.returncode == 2 and flag[0] in proc.stderr and proc.stdout == ""
        proc = run("bench", "--against", "pinocchio", *flag)
        assert proc.returncode == 2 and flag[0] in proc.stderr and proc.stdout == ""
    proc = run("bench", "--baseline", "no-such-revision", "--robot", "planar2")
    assert proc.returncode == 2 and "--baseline" in proc.stderr and proc.stdout == ""
    proc = run("bench", "--baseline", "HEAD", "--robot", "no_such_robot")
    assert proc.returncode == 2 and "--robot" in proc.stderr and proc.stdout == ""


def test_every_option_has_help_and_shows_its_default():
    """Every option of every pyadapt and modelgen command says what it does in --help, and a
    default is shown where there is one."""
    import argparse

    import modelgen.cli
    import pyadapt.cli

    for module, prog in ((pyadapt.cli, "pyadapt"), (modelgen.cli, "modelgen")):
        parsers = {}

        def capture(self, *args, **kwargs):
            parsers[prog] = self
            raise SystemExit(0)

        original = argparse.ArgumentParser.parse_args
        argparse.ArgumentParser.parse_args = capture
        try:
            with pytest.raises(SystemExit):
                module.main(["--help"])
        finally:
            argparse.ArgumentParser.parse_args = original
        sub = next(a for a in parsers[prog]._actions
                   if isinstance(a, argparse._SubParsersAction))
        for name, parser in sub.choices.items():
            for action in parser._actions:
                if action.option_strings and action.dest != "help":
                    assert action.help, f"{prog} {name} {action.option_strings}: no help"
    out = run("bench", "--help").stdout
    assert "(default: 1000000)" in out and "no progress bars" in out
