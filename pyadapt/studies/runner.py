"""One runner for the studies (`pyadapt tune`, `pyadapt sweep`): closed-loop runs in C on Dask.

A *run* is a plain dict (picklable, so any Dask worker can take it): the experiment as a dict
(the keys of an experiment file, `robot` a bundled name or an absolute spec path) plus
overrides — `theta0` (initial estimates), `seed`, trajectory and noise tables. `run_closed_loop`
executes it with the generated C core (`pyadapt.native.bindings`: the whole sampled loop, plant
included, in one call, without logging the controller state) and returns scalar metrics.

`Runner` submits runs to a Dask cluster: a `LocalCluster` of worker processes on this machine
by default, or an existing scheduler by address (`--scheduler tcp://host:8786`; its workers
need this package installed). Each worker builds the robot's cffi extension on first use; the
build cache (`build/native/`, or `$PYADAPT_CACHE`) is keyed by the sources and race-free, so
workers on one machine share it. Results come back in submission order, so the same runs give
the same numbers whatever the cluster (each run is deterministic: seeded noise, fixed steps).

`run_parallel` is the local counterpart for the case lists of `pyadapt reproduce` and
`pyadapt lab`: a job per (case, backend) on a process pool, with a progress bar.
"""
from __future__ import annotations

import functools
import json
import math
import os
import time

import numpy as np

from pyadapt.studies.experiment import Experiment, ExperimentError, validate
from pyadapt.metrics import highpass_rms

WAIT_FOR_WORKERS = 60   # s: an existing scheduler must have a worker by then
EXPERIMENT_KEYS = ("robot", "controller", "mode", "duration", "Ts", "plant_substeps", "seed",
                   "trajectory", "noise", "params", "description", "divergence_error", "payload")


def experiment_to_dict(exp: Experiment) -> dict:
    # no payload: no key (the dict is also written back as an experiment file; TOML has no null)
    return {k: getattr(exp, k) for k in EXPERIMENT_KEYS
            if not (k == "payload" and exp.payload is None)}


def experiment_from_dict(data: dict, source="<run>") -> Experiment:
    fields = {k: v for k, v in data.items() if k in EXPERIMENT_KEYS}
    return validate(Experiment(source=str(source), **fields))


@functools.lru_cache(maxsize=4)
def _reference(trajectory: str, n: int, steps: int, Ts: float) -> np.ndarray:
    """[q_d, qd_d, qdd_d] at the steps + 1 samples (read-only): kept per process, as a study's
    runs share a few trajectories and evaluating the prefiltered reference was a third of a
    run's time (45 of 137 ms per 60 s arm3 run)."""
    from pyadapt.trajectories import make_trajectory

    t = np.arange(steps + 1) * Ts
    ref = np.concatenate(make_trajectory(json.loads(trajectory), n).evaluate(t), axis=1)
    ref.flags.writeable = False
    return ref


def run_closed_loop(run: dict) -> dict:
    """Execute one run (see the module docstring) in C; returns its metrics:
    rms_error (rad or m, all joints, second half), peak_error, torque_hf_rms (per joint, above
    10 Hz, second half), hf_rel (mean of torque_hf_rms / torque scale), saturation (fraction of
    samples with a joint at its torque limit), status_events (steps whose status was not PA_OK:
    an error, a rejected sample or the covariance warning), diverged, diverged_at, seconds (wall time)."""
    from pyadapt.controllers.base import Reference
    from pyadapt.native.bindings import NativeController

    t0 = time.perf_counter()
    exp = experiment_from_dict(run["experiment"])
    model = exp.model()
    cls, cfg_cls = _controller_classes(exp.controller)
    params = dict(exp.params)
    if cfg_cls.__name__ == "EKFConfig":
        params.setdefault("Ts", exp.Ts)
    theta0 = None if run.get("theta0") is None else np.asarray(run["theta0"], float)
    controller = cls(model, cfg_cls(**params), theta0=theta0)
    sensor = exp.make_sensor()
    steps = int(round(exp.duration / exp.Ts))
    ref = _reference(json.dumps(exp.trajectory, sort_keys=True), model.n, steps, exp.Ts)
    n = model.n
    rq, rqd, rqdd = ref[:, :n], ref[:, n:2 * n], ref[:, 2 * n:]
    native = NativeController(model, controller, exp.Ts)
    native.reset(rq[0].copy(), Reference(rq[0], rqd[0], rqdd[0]))
    noise, lsb = None, 0.0
    if sensor.kind == "uniform":   # the draws of pyadapt.sim.simulate, in the same order
        noise = np.array([sensor.measure(np.zeros(model.n)) for _ in range(steps)])
    elif sensor.kind == "quantize":
        lsb = sensor.lsb
    theta_plant = model.theta_true if run.get("theta_plant") is None else \
        np.asarray(run["theta_plant"], float)
    switch = exp.plant_switch(model)   # a [payload]: the plant changes at its sample
    if switch is not None:
        switch = (switch[0], switch[1] - model.theta_true + theta_plant)
    done, q, _qd, tau, _, status = native.simulate(theta_plant, ref, noise, lsb, rq[0].copy(), steps,
                                           exp.plant_substeps, exp.divergence_error,
                                           log_state=False, theta_switch=switch)
    diverged = bool(native.last_diverged)
    half = done // 2
    err = q[half:done] - rq[half:done]
    limit = model.torque_limit
    tau_scale = limit if limit is not None else np.maximum(np.abs(tau).max(axis=0), 1.0)
    hf = highpass_rms(tau[half:done], exp.Ts) if done - half >= 4 else np.zeros(model.n)
    sat = 0.0
    if limit is not None and done:
        sat = float(np.mean(np.any(np.abs(tau[:done]) >= limit * (1 - 1e-9), axis=1)))
    events = int(np.count_nonzero(status[:done] != 0))   # steps with any status but PA_OK
    finite = bool(err.size) and bool(np.all(np.isfinite(err)))
    return {
        "rms_error": float(np.sqrt(np.mean(err ** 2))) if finite else math.inf,
        "peak_error": float(np.abs(err).max()) if finite else math.inf,
        "torque_hf_rms": [float(v) for v in hf],
        "hf_rel": float(np.mean(hf / tau_scale)) if np.all(np.isfinite(hf)) else math.inf,
        "saturation": sat,
        "status_events": events,
        "status_rate": events / max(done, 1),
        "diverged": diverged,
        "diverged_at": done * exp.Ts if diverged else None,
        "duration": exp.duration,
        "seconds": time.perf_counter() - t0,
    }


def study_settings(path, table_name: str, defaults: dict) -> dict:
    """The experiment file's `[tune]` or `[sweep]` table over `defaults`; unknown keys and a
    table that is not one are bad input naming the key."""
    import tomllib
    from pathlib import Path

    data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    table = data.get(table_name, {})
    if not isinstance(table, dict):
        raise ExperimentError(path, table_name, "expected a table")
    extra = sorted(set(table) - set(defaults))
    if extra:
        raise ExperimentError(path, f"{table_name}.{extra[0]}",
                              f"unknown key (allowed: {', '.join(sorted(defaults))})")
    return {**defaults, **table}


def _controller_classes(name):
    from pyadapt.studies.experiment import CONTROLLERS
    return CONTROLLERS[name]


def check_c_experiment(exp: Experiment):
    """The studies run the C core: sampled mode, output-feedback controllers."""
    from pyadapt.studies.experiment import c_supported
    if exp.mode != "sampled":
        raise ExperimentError(exp.source, "mode", "studies run the C core: mode must be 'sampled'")
    if not c_supported(exp):
        raise ExperimentError(exp.source, "controller", "studies run the C core: lee-khalil, "
                              "craig or ekf without full_state")


# The local cluster's bookkeeping, slowed so that it leaves the two cores to the runs: an idle
# LocalCluster of 2 workers used 16 % of a core with Dask's defaults (the nannies' memory
# monitor every 100 ms, every process's event-loop tick every 20 ms, the system monitor every
# 0.5 s, the workers' statistical profiler sampling the running task every 10 ms) and 3 % with
# these (measured with psutil over 10 s). Memory limits are still enforced, once a second.
LOCAL_WORKER_CONFIG = {"distributed.worker.profile.enabled": False,
                       "distributed.admin.system-monitor.interval": "5s",
                       "distributed.admin.system-monitor.gil.enabled": False,
                       "distributed.worker.memory.monitor-interval": "1s",
                       "distributed.admin.tick.interval": "500ms"}
CHUNKS_PER_WORKER = 4     # tasks per worker and map: few enough that Dask's per-task cost
                          # stays small, enough that the last chunk does not keep one worker
                          # busy alone for long


def _run_chunk(job):
    fn, items = job
    return [fn(item) for item in items]


class Runner:
    """Map runs over a Dask cluster (LocalCluster of `workers` processes, or `scheduler`)."""

    def __init__(self, scheduler: str | None = None, workers: int = 2):
        from dask.distributed import Client, LocalCluster

        self.cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise ExperimentError("--scheduler", None,
                                      f"cannot connect to {scheduler!r}: {exc}") from None
            try:
                self.client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS)
            except TimeoutError:
                self.client.close()
                raise ExperimentError("--scheduler", None, f"{scheduler!r} has no workers "
                                      f"(waited {WAIT_FOR_WORKERS} s)") from None
        else:
            if workers < 1:
                raise ExperimentError("--workers", None, "need at least one worker")
            # one thread per process: the C loop holds the GIL-free CPU, processes scale
            import dask
            with dask.config.set(LOCAL_WORKER_CONFIG):
                self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                            processes=True, dashboard_address=None,
                                            silence_logs=40)
            self.client = Client(self.cluster)

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def map(self, fn, items, progress=None, chunks_per_worker=CHUNKS_PER_WORKER):
        """[fn(item) for item in items], computed on the cluster, in order. `progress` is a
        tqdm bar (or None) advanced as runs finish. The items go out in chunks, about
        `chunks_per_worker` per worker (one task per chunk): a task costs the scheduler,
        which shares this machine's cores with the workers, a few milliseconds each way."""
        from dask.distributed import as_completed

        items = list(items)
        size = max(1, math.ceil(len(items) / (chunks_per_worker * max(self.n_workers, 1))))
        chunks = [(fn, items[i:i + size]) for i in range(0, len(items), size)]
        futures = self.client.map(_run_chunk, chunks, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out = [None] * len(chunks)
        for fut in as_completed(futures):
            out[index[fut.key]] = fut.result()
            if progress is not None:
                progress.update(len(out[index[fut.key]]))
        return [r for chunk in out for r in chunk]

    def close(self):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def pool_unordered(job, items, workers):
    """job(item) for every item on up to `workers` processes, yielding the results as they
    finish. A worker that dies (a crash in native code, a sanitizer's abort) raises
    BrokenProcessPool here; multiprocessing.Pool would wait for it forever."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=max(1, min(workers, len(items)))) as pool:
        for future in as_completed([pool.submit(job, item) for item in items]):
            yield future.result()


def run_parallel(job, items, workers=None, progress=True, desc="runs"):
    """job((case, backend)) for every (case, backend) item on a process pool (2 workers by
    default) with a progress bar. Each job returns a tuple whose first element is its case;
    the results come back in the items' order."""
    workers = workers or min(2, os.cpu_count() or 1)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(items), desc=desc, unit="run")
    out = []
    for result in pool_unordered(job, items, workers):
        out.append(result)
        if bar:
            bar.update(1)
            bar.set_postfix_str(result[0].id)
    if bar:
        bar.close()
    order = {case.id: i for i, (case, _) in enumerate(items)}
    return sorted(out, key=lambda result: order[result[0].id])


def replace_params(exp_dict: dict, **params) -> dict:
    out = dict(exp_dict)
    out["params"] = {**exp_dict["params"], **params}
    return out

