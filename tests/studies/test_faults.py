"""The fault campaign (pyadapt.studies.faults, `pyadapt faults`): a fast subset in the default suite."""
import json
from pathlib import Path

import numpy as np
import pytest

from pyadapt.cli import main
from pyadapt.studies.faults import KINDS, Episode, campaign_episodes, fault_arrays, run_campaign


def test_fault_arrays_put_each_kind_on_the_chosen_joints():
    for kind, value in KINDS.items():
        fault, hold = fault_arrays(kind, 3, 4, 10, 3, "1")
        rows = slice(3, 7)
        if value is None:
            assert hold[rows, 1].all() and hold.sum() == 4 and not fault.any()
        else:
            np.testing.assert_array_equal(fault[rows, 1], value)
            assert np.count_nonzero(fault) == 4 and not hold.any()
    fault, _ = fault_arrays("nan", 8, 100, 10, 2, "all")      # clipped at the run's end
    assert np.isnan(fault[8:]).all() and not np.isnan(fault[:8]).any()


@pytest.mark.parametrize("durations,joints", [
    ((1, 1000), ("all",)),
    pytest.param((1, 10, 100, 1000), ("0", "all"), marks=pytest.mark.slow)])
def test_planar2_recovers_every_episode(durations, joints):
    """Every kind, all three controllers (the default suite: 1 and 1000 samples on every
    sensor at once; the slow run: the whole planar2 campaign)."""
    episodes = campaign_episodes(robots=("planar2",), durations=durations, joints=joints)
    rows = run_campaign(episodes, progress=False)
    assert len(rows) == len(episodes) == 3 * len(KINDS) * len(durations) * len(joints)
    bad = [r for r in rows if not r["recovered"]]
    assert not bad, bad[:3]
    for r in rows:
        assert r["finite"] and r["theta_in_bounds"] and r["recovery_time"] <= 0.5
        assert r["error"] <= r["error_limit"]
        counts = r["status_counts"]
        if r["fault"] not in ("stuck",):
            assert counts["PA_WARN_OUTLIER"] >= r["samples"]


def test_cli_json_rows(capsys):
    assert main(["faults", "--robot", "carleton", "--controller", "craig", "--fault", "nan",
                 "--fault", "jump+1000", "--samples", "10", "--joints", "all", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 2
    for r in rows:
        assert {"robot", "controller", "fault", "samples", "recovered", "recovery_time",
                "open_loop_rate", "blind_amplification", "within_horizon"} <= set(r)
        assert r["open_loop_rate"] == 0.0 and r["within_horizon"]   # Carleton: no gravity
        assert r["robot"] == "carleton" and r["samples"] == 10 and r["recovered"]


def test_cli_runs_a_spec_outside_the_checkout_on_its_model_based_gains(tmp_path, capsys):
    """--robot takes a spec path: the robot's model-based starting gains (pyadapt gains), with
    their own stuck gate, on the default trajectory. A short dropout of every sensor and a
    long one of the only sensor of a one-joint arm come back."""
    spec = tmp_path / "pend1.toml"
    spec.write_text((Path(__file__).parents[1] / "fixtures" / "pend1.toml").read_text())
    assert main(["faults", "--robot", str(spec), "--controller", "craig", "--controller",
                 "lee-khalil", "--fault", "nan", "--samples", "10", "--samples", "100",
                 "--joints", "all", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 4 and {r["robot"] for r in rows} == {str(spec)}
    for r in rows:
        assert r["recovered"], r
        assert r["finite"] and r["theta_in_bounds"] and r["recovery_time"] <= 0.5


@pytest.mark.parametrize("args", [["--robot", "nosuch"], ["--robot", "missing.toml"],
                                  ["--fault", "smoke"],
                                  ["--samples", "0"], ["--controller", "pid"]])
def test_cli_bad_arguments_exit_2(args, capsys):
    assert main(["faults", *args, "--no-progress"]) == 2
    assert "error:" in capsys.readouterr().err


def test_table_names_every_robot_and_controller():
    from pyadapt.studies.faults import format_table
    rows = run_campaign([Episode("planar2", c, "nan", 10) for c in ("craig", "ekf")],
                        progress=False)
    text = format_table(rows)
    assert "planar2   craig" in text and "planar2   ekf" in text
    assert "total: 2 of 2 episodes recovered" in text


def test_open_loop_rate_of_a_pendulum_link():
    """arm3's last link alone (the others held), gravity along -y: an inverted pendulum above
    the horizontal, rate sqrt(m g c sin(phi) / I) with the spec's mass 0.8 kg, centre of mass
    0.125 m from the joint and I = izz + m c^2 + rotor inertia; zero below the horizontal."""
    from pyadapt.studies.faults import open_loop_rate
    from pyadapt.model import load_robot

    model = load_robot("arm3")
    inertia = 0.0045 + 0.8 * 0.125 ** 2 + 0.01
    for phi in (np.pi / 2, 0.3, -0.5):
        q = np.array([phi, 0.0, 0.0])
        expect = np.sqrt(max(0.0, 0.8 * 9.81 * 0.125 * np.sin(phi) / inertia))
        assert open_loop_rate(model, q, [2]) == pytest.approx(expect, rel=1e-6, abs=1e-9)
    assert open_loop_rate(load_robot("planar2"), np.array([0.3, 0.2])) == 0.0   # horizontal


def _sanitizer_runtimes():
    """gcc's ASan and UBSan runtimes (for LD_PRELOAD), or None."""
    import shutil
    import subprocess
    from pathlib import Path
    if shutil.which("gcc") is None:
        return None
    libs = [subprocess.run(["gcc", f"-print-file-name={lib}"], capture_output=True,
                           text=True).stdout.strip() for lib in ("libasan.so", "libubsan.so")]
    return libs if all(Path(p).is_absolute() and Path(p).is_file() for p in libs) else None


@pytest.mark.slow   # sanitizer builds of four robots' C cores, then 192 episodes
def test_campaign_runs_clean_under_asan_and_ubsan(tmp_path):
    """`pyadapt faults` on C cores built by gcc with -fsanitize=address,undefined (gcc's
    runtimes preloaded into Python, -fno-sanitize-recover: a finding aborts its worker, and a
    dead worker fails the campaign): every fault kind, 10 and 1000 samples on every sensor,
    four robots, three controllers. The extensions are instrumented (they call the sanitizers'
    report functions), the run exits 0 with no finding, and every episode stays finite with
    theta in its bounds."""
    import os
    import subprocess
    import sys

    runtimes = _sanitizer_runtimes()
    if runtimes is None:
        pytest.skip("needs gcc with libasan and libubsan")
    cache = tmp_path / "cache"
    env = dict(os.environ, CC="gcc", PYADAPT_CACHE=str(cache), ASAN_OPTIONS="detect_leaks=0",
               LD_PRELOAD=" ".join(runtimes),
               PYADAPT_CFLAGS="-O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all "
                              "-fno-omit-frame-pointer")
    args = [sys.executable, "-m", "pyadapt.cli", "faults", "--json", "--no-progress",
            "--joints", "all", "--samples", "10", "--samples", "1000"]
    try:
        proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=1800)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"no result in 30 min; stderr: {(exc.stderr or b'')[-4000:]!r}")
    assert proc.returncode == 0, proc.stderr[-4000:]
    for finding in ("runtime error", "AddressSanitizer", "UndefinedBehaviorSanitizer"):
        assert finding not in proc.stderr, proc.stderr[-4000:]
    rows = json.loads(proc.stdout)
    assert len(rows) == 4 * 3 * len(KINDS) * 2
    assert all(r["finite"] and r["theta_in_bounds"] for r in rows)
    extensions = sorted(cache.rglob("_pyadapt_*.so"))
    assert {p.name.split("_")[2] for p in extensions} == {"planar2", "carleton", "arm3", "ur5"}
    for so in extensions:
        symbols = subprocess.run(["nm", "-D", str(so)], capture_output=True, text=True).stdout
        assert "__asan_report" in symbols and "__ubsan_handle" in symbols, so.name
