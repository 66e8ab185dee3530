"""`pyadapt tune` and `pyadapt sweep` on Dask: a real LocalCluster with 2 worker processes,
and separately `dask scheduler` + `dask worker` subprocesses reached by address."""
import csv
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pyadapt.cli import main
from pyadapt.studies.experiment import load_experiment, run_experiment
from pyadapt.studies.runner import experiment_to_dict, run_closed_loop

EXPERIMENT = """robot = "scara4"
controller = "craig"
duration = 2.0
Ts = 0.002
[trajectory]
kind = "sines"
amplitude = [0.3, 0.3, 0.05, 0.3]
y0 = [0.0, 0.0, 0.1, 0.0]
[noise]
kind = "quantize"
bits = 16
[params]
kp = 400.0
kv = 40.0
psi = 5.0
K1 = 200.0
K2 = 40000.0
gamma = 0.0003
scale_by_initial = true
[tune]
trials = 4
batch = 2
seed = 3
amplitudes = [1.0]
seeds = [1, 2]
[sweep]
initial_error = [0.0, 0.3]
seeds = [1, 2]
payload = [0.0, 1.0]
"""


@pytest.fixture
def experiment(tmp_path):
    path = tmp_path / "exp.toml"
    path.write_text(EXPERIMENT)
    return path


def read_trials(folder):
    with open(folder / "trials.csv") as fh:
        return list(csv.DictReader(fh))


def test_run_closed_loop_matches_simulate(experiment):
    """The runner's metrics from its own C call == those of the logged simulate() run."""
    exp = load_experiment(experiment)
    res = run_closed_loop({"experiment": experiment_to_dict(exp)})
    result, _ = run_experiment(exp, backend="c")
    half = len(result.t) // 2
    rms = np.sqrt(np.mean(result.error[half:] ** 2))
    assert res["rms_error"] == pytest.approx(rms, rel=1e-12)
    assert res["peak_error"] == pytest.approx(np.abs(result.error[half:]).max(), rel=1e-12)
    assert not res["diverged"] and res["status_events"] == 0


def test_tune_local_cluster_outputs_and_resume(experiment, tmp_path, capsys):
    out = tmp_path / "tune"
    assert main(["tune", str(experiment), "--out", str(out), "--workers", "2",
                 "--no-progress"]) == 0
    assert "factor" in capsys.readouterr().out
    for f in ("best.toml", "best_config.h", "trials.csv", "summary.json", "study.db",
              "objective_history.png", "pareto.png"):
        assert (out / f).is_file(), f
    rows = read_trials(out)
    assert len(rows) == 4
    assert [float(rows[0][k]) for k in ("bandwidth", "observer", "psi", "gamma")] == [1.0] * 4
    summary = json.loads((out / "summary.json").read_text())
    assert summary["workers"] == 2 and summary["trials"] == 4
    objectives = [float(r["objective"]) for r in rows]
    assert summary["best_objective"] == min(objectives)
    assert summary["factor"] == pytest.approx(objectives[0] / min(objectives))
    # the best file is an experiment file that reproduces the best trial's first run
    best = load_experiment(out / "best.toml")
    assert best.controller == "craig" and "scara4_craig_tuned_config" in \
        (out / "best_config.h").read_text()
    # resume: two more trials, the first four untouched
    assert main(["tune", str(experiment), "--out", str(out), "--trials", "6",
                 "--no-progress"]) == 0
    again = read_trials(out)
    assert len(again) == 6 and again[:4] == rows


def _start(cmd, log):
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)


@pytest.mark.slow
def test_tune_through_a_scheduler_address_gives_the_local_numbers(experiment, tmp_path):
    """`dask scheduler` + `dask worker` subprocesses on 127.0.0.1 (they exit by themselves:
    idle timeout, death timeout; stopped here in any case): same trials as the LocalCluster."""
    dask = Path(sys.executable).with_name("dask")
    if not dask.exists():
        dask = shutil.which("dask")
    if not dask:
        pytest.skip("dask CLI not found")
    local = tmp_path / "local"
    assert main(["tune", str(experiment), "--out", str(local), "--no-progress"]) == 0
    sched_file = tmp_path / "scheduler.json"
    log = open(tmp_path / "dask.log", "w")
    procs = [_start([str(dask), "scheduler", "--host", "127.0.0.1", "--port", "0",
                     "--no-dashboard", "--scheduler-file", str(sched_file),
                     "--idle-timeout", "120"], log)]
    try:
        deadline = time.time() + 60
        while not sched_file.exists() and time.time() < deadline:
            time.sleep(0.2)
        assert sched_file.exists(), (tmp_path / "dask.log").read_text()
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(_start([str(dask), "worker", address, "--nworkers", "2", "--nthreads",
                             "1", "--no-dashboard", "--death-timeout", "60"], log))
        remote = tmp_path / "remote"
        assert main(["tune", str(experiment), "--out", str(remote), "--scheduler", address,
                     "--no-progress"]) == 0
        assert main(["sweep", str(experiment), "--out", str(tmp_path / "sw"), "--scheduler",
                     address, "--no-progress"]) == 0
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()
    assert read_trials(remote) == read_trials(local)
    assert json.loads((remote / "summary.json").read_text())["workers"] >= 1


@pytest.mark.slow   # a Dask cluster and a grid of runs
def test_sweep_grid_outputs_with_a_payload_factor(experiment, tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", str(experiment), "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 8 and summary["skipped"] == []
    levels = {r["level"]: r for r in summary["by_factor"]["initial_error"]}
    assert set(levels) == {0.0, 0.3} and all(r["runs"] == 4 for r in levels.values())
    assert {r["level"] for r in summary["by_factor"]["payload"]} == {0.0, 1.0}
    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8 and {r["seeds"] for r in rows} == {"1", "2"}
    assert summary["success_rate"] == sum(r["success"] == "True" for r in rows) / 8
    # the 1 kg runs' plant differs from their payload-free twins' (same other levels)
    key = lambda r: (r["initial_error"], r["seeds"], r["encoder_bits"], r["amplitude"])  # noqa
    free = {key(r): float(r["rms_error"]) for r in rows if float(r["payload"]) == 0.0}
    assert all(float(r["rms_error"]) != free[key(r)] for r in rows if float(r["payload"]) > 0)
    for f in ("success_by_factor.png", "error_by_factor.png"):
        assert (out / f).is_file()


@pytest.mark.parametrize("table,message", [
    ("[tune]\ntrials = 0\n", "tune.trials"),
    ("[tune]\nknobs = [\"nope\"]\n", "tune.knobs"),
    ("[tune]\nspeed = 1\n", "tune.speed"),
])
def test_tune_bad_settings_exit_2(tmp_path, capsys, table, message):
    path = tmp_path / "bad.toml"
    path.write_text(EXPERIMENT.split("[tune]")[0] + table)
    out = tmp_path / "out"
    assert main(["tune", str(path), "--out", str(out), "--no-progress"]) == 2
    assert message in capsys.readouterr().err and not out.exists()


def test_sweep_bad_settings_exit_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(EXPERIMENT.split("[tune]")[0] + "[sweep]\ndesign = \"lhs\"\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "sweep.design" in capsys.readouterr().err


def test_study_needs_the_c_core(tmp_path, capsys):
    path = tmp_path / "cont.toml"
    path.write_text(EXPERIMENT.replace('Ts = 0.002', 'Ts = 0.002\nmode = "continuous"'))
    assert main(["tune", str(path), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "mode" in capsys.readouterr().err


def test_uniform_noise_seeds_change_the_runs(experiment):
    exp = experiment_to_dict(load_experiment(experiment))
    exp["noise"] = {"kind": "uniform", "bits": 12}
    a = run_closed_loop({"experiment": {**exp, "seed": 1}})
    b = run_closed_loop({"experiment": {**exp, "seed": 2}})
    c = run_closed_loop({"experiment": {**exp, "seed": 1}})
    assert a["rms_error"] != b["rms_error"] and a["rms_error"] == c["rms_error"]


def test_no_worse_than_start_penalises_only_the_excess():
    from pyadapt.studies.tune import constrained

    s = {"no_worse_than_start": ["hf_rel", "saturation"], "constraint_penalty": 1000.0}
    start = {"objective": 10.0, "hf_rel": 0.002, "saturation": 0.0, "diverged": 0}
    better = {"objective": 5.0, "hf_rel": 0.0019, "saturation": 0.0, "diverged": 0}
    noisier = {"objective": 5.0, "hf_rel": 0.0022, "saturation": 0.0, "diverged": 0}
    saturating = {"objective": 5.0, "hf_rel": 0.001, "saturation": 0.01, "diverged": 0}
    assert constrained(better, start, s) == 5.0
    assert constrained(noisier, start, s) == pytest.approx(5.0 + 1000.0 * 0.1)
    assert constrained(saturating, start, s) == pytest.approx(5.0 + 1000.0 * 0.01 / 1e-3)
    assert constrained(noisier, None, s) == 5.0 == constrained(noisier, start, {
        **s, "no_worse_than_start": []})


@pytest.mark.parametrize("table,message", [
    ('plant = "moon"\n', "tune.plant"),
    ('no_worse_than_start = ["speed"]\n', "tune.no_worse_than_start"),
    ('plant = "lab-twin"\n', "tune.plant"),          # scara4 has no lab twin
])
def test_tune_plant_settings_exit_2(tmp_path, capsys, table, message):
    path = tmp_path / "bad.toml"
    path.write_text(EXPERIMENT.split("[sweep]")[0] + table)
    out = tmp_path / "out"
    assert main(["tune", str(path), "--out", str(out), "--no-progress"]) == 2
    assert message in capsys.readouterr().err and not out.exists()


@pytest.mark.slow   # lab-twin runs per trial
def test_tune_on_the_lab_twin(tmp_path):
    """`plant = "lab-twin"`: trials run the twin's protocol (pyadapt.studies.lab); the start trial is
    the file's gains and the best one is no noisier and saturates no more than it."""
    text = (Path(__file__).resolve().parents[2] / "experiments"
            / "carleton_craig_twin_tune.toml").read_text()
    text = re.sub(r"(?m)^duration = .*$", "duration = 6.0", text)
    text = re.sub(r"(?m)^trials = .*$", "trials = 4", text)
    path = tmp_path / "twin.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["tune", str(path), "--out", str(out), "--no-progress"]) == 0
    rows = read_trials(out)
    assert len(rows) == 4 and all(float(rows[0][k]) == 1.0 for k in ("psi", "gamma"))
    start = rows[0]
    for r in rows[1:]:     # each objective = band / 1 mrad + 10 hf_rel + 10 sat + the excess
        if r["diverged"] != "0":
            continue
        base = float(r["rms_error"]) / 1e-3 + 10 * float(r["hf_rel"]) + 10 * float(r["saturation"])
        excess = max(0.0, (float(r["hf_rel"]) - float(start["hf_rel"])) / float(start["hf_rel"]))
        excess += max(0.0, (float(r["saturation"]) - float(start["saturation"])) / 1e-3)
        assert float(r["objective"]) == pytest.approx(base + 1000.0 * excess, rel=1e-9)
    assert load_experiment(out / "best.toml").controller == "craig"


@pytest.mark.slow   # times 1 and 2 workers
def test_throughput_rows_and_identical_results_on_both_runners(experiment):
    """`tune --throughput`: one row per (repetition, runner, worker count), and the same runs
    give the same objective on Dask and on the plain process pool, with 1 or 2 workers."""
    from pyadapt.studies.tune import speedups, throughput

    rows = throughput(experiment, runs_per_worker=2, repeats=1)
    assert [(r["runner"], r["workers"]) for r in rows] == \
        [("dask", 1), ("dask", 2), ("processes", 1), ("processes", 2)]
    assert len({r["objective"] for r in rows}) == 1
    assert all(r["runs"] == 4 and r["trials"] == 2 and r["seconds"] > 0 for r in rows)
    for runner in ("dask", "processes"):
        (up,) = speedups(rows, runner)
        two, one = [r for r in rows if r["runner"] == runner][::-1]
        assert up == pytest.approx(two["trials_per_second"] / one["trials_per_second"])


def test_runner_map_chunks_keep_order_and_count_every_item():
    """Runner.map sends the items in chunks (a few per worker): the results come back in the
    items' order, one per item, and the progress bar counts items, not chunks."""
    from pyadapt.studies.runner import Runner

    class Bar:
        n = 0

        def update(self, k):
            self.n += k

    items = [-i for i in range(11)]          # 11 items: no chunk size divides them evenly
    bar = Bar()
    with Runner(None, 2) as runner:
        assert runner.map(abs, items, progress=bar, chunks_per_worker=2) == list(range(11))
        assert bar.n == 11
        assert runner.map(abs, [], progress=bar) == []


def _square_or_die(x):
    import os
    if x == 3:
        os._exit(7)            # a worker that dies, as a native crash or a sanitizer abort would
    return x * x


def test_the_process_pool_returns_every_result_and_raises_when_a_worker_dies():
    from concurrent.futures.process import BrokenProcessPool

    from pyadapt.studies.runner import pool_unordered
    assert sorted(pool_unordered(_square_or_die, [0, 1, 2, 4], 2)) == [0, 1, 4, 16]
    with pytest.raises(BrokenProcessPool):
        list(pool_unordered(_square_or_die, [0, 1, 2, 3, 4, 5], 2))
