"""The `pyadapt gains`, `pyadapt tune` and `pyadapt sweep` subcommands (registered by
pyadapt.cli; exit codes as there: 0 success, 2 bad input, 1 internal failure)."""
from __future__ import annotations

import json
import statistics
from pathlib import Path

from pyadapt.studies.experiment import ExperimentError

CONTROLLERS = ("lee-khalil", "craig", "ekf")


def cmd_gains(args) -> int:
    from pyadapt.studies.gains import (dump_toml, experiment_dict, format_gains, resolve_robot, robot_gains,
                        robot_reference)

    if args.duration <= 0:
        raise ExperimentError("--duration", None, "must be positive")
    robot = resolve_robot(args.spec)
    model, gs = robot_gains(robot)
    controllers = [args.controller] if args.controller else list(CONTROLLERS)
    if args.out and not args.controller:
        raise ExperimentError("--out", None, "writes one experiment file: give --controller too")
    print(format_gains(model, gs, controllers))
    files = []
    for c in controllers:
        out = Path(args.out) if args.out else Path("out") / "gains" / f"{model.name}_{c}.toml"
        data = experiment_dict(model, gs, c, robot_reference(robot, out), args.duration)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(dump_toml(data))
        tmp.replace(out)
        files.append(out)
    print("experiment file(s): " + ", ".join(str(f) for f in files))
    if args.check:
        from pyadapt.studies.experiment import load_experiment
        from pyadapt.studies.runner import experiment_to_dict, run_closed_loop
        print(f"closed loop in C, {args.duration:g} s each:")
        for c, f in zip(controllers, files):   # the written files, as `pyadapt simulate` reads them
            res = run_closed_loop({"experiment": experiment_to_dict(load_experiment(f))})
            print(f"  {c}: diverged={res['diverged']} status_events={res['status_events']} "
                  f"rms error {res['rms_error']:.3g} peak {res['peak_error']:.3g} "
                  f"torque HF/limit {res['hf_rel']:.3g} saturation {res['saturation']:.3g}")
    if args.lab:
        from pyadapt.studies.labgains import compare, format_rows, load_tuned
        if model.name != "carleton":
            raise ExperimentError("--lab", None, "the lab twin is of the Carleton robot")
        rows = compare({c: gs.experiment_params(c) for c in controllers},
                       load_tuned(args.tuned or []), duration=args.lab_duration)
        print(f"Carleton lab twin, {args.lab_duration:g} s of the Warshaw trajectory:")
        print(format_rows(rows))
    return 0


def cmd_tune(args) -> int:
    from pyadapt.studies.tune import speedups, throughput, tune

    out = Path(args.out or Path("out") / "tune" / Path(args.experiment).stem)
    if args.trials is not None and args.trials < 1:
        raise ExperimentError("--trials", None, "must be positive")
    if args.throughput:
        rows = throughput(args.experiment)
        out.mkdir(parents=True, exist_ok=True)
        (out / "throughput.json").write_text(json.dumps(rows, indent=2) + "\n")
        for r in rows:
            print(f"repeat {r['repeat']}, {r['runner']}: {r['workers']} worker(s): {r['trials']} "
                  f"trials ({r['runs']} runs) in {r['seconds']:.2f} s = "
                  f"{r['trials_per_second']:.3f} trials/s")
        workers = max(r["workers"] for r in rows)
        for runner, label in (("dask", "Dask runner"), ("processes", "plain processes (ceiling)")):
            ups = speedups(rows, runner)
            if ups:
                print(f"speed-up with {workers} workers, {label}: median "
                      f"{statistics.median(ups):.2f}x (range {min(ups):.2f}-{max(ups):.2f}x, "
                      f"{len(ups)} repetitions)")
        return 0
    summary = tune(args.experiment, out, scheduler=args.scheduler, workers=args.workers,
                   trials=args.trials, progress=not args.no_progress)
    print(f"{summary['robot']} {summary['controller']}: {summary['trials']} trials, objective "
          f"{summary['start_objective']:.4g} -> {summary['best_objective']:.4g} "
          f"(factor {summary['factor']:.2f}) in {summary['wall_seconds']:.0f} s on "
          f"{summary['workers']} worker(s) -> {out / 'best.toml'}")
    return 0


def cmd_sweep(args) -> int:
    from pyadapt.studies.sweep import sweep

    out = Path(args.out or Path("out") / "sweep" / Path(args.experiment).stem)
    summary = sweep(args.experiment, out, scheduler=args.scheduler, workers=args.workers,
                    progress=not args.no_progress)
    print(f"{summary['robot']} {summary['controller']}: {summary['runs']} runs, success rate "
          f"{summary['success_rate']:.2f} in {summary['wall_seconds']:.0f} s -> {out}")
    for item in summary["skipped"]:
        print(f"  skipped {item['factor']}: {item['reason']}")
    return 0


def add_parsers(sub):
    g = sub.add_parser("gains", help="model-based starting gains -> experiment file(s)")
    g.add_argument("spec", metavar="SPEC_OR_ROBOT", help="bundled robot name or spec .toml path")
    g.add_argument("--controller", choices=CONTROLLERS, help="one controller (default: all)")
    g.add_argument("--out", help="experiment file to write (needs --controller; default: "
                                 "out/gains/<robot>_<controller>.toml)")
    g.add_argument("--duration", type=float, default=30.0, help="run length in the file, s")
    g.add_argument("--check", action="store_true", help="also run each file in C and report")
    g.add_argument("--lab", action="store_true", help="carleton: compare with the paper's "
                   "hand-tuned gains on the lab twin (pyadapt/studies/labgains.py)")
    g.add_argument("--tuned", nargs="*", help="with --lab: `pyadapt tune` output folders")
    g.add_argument("--lab-duration", type=float, default=150.0, help="with --lab: s")
    g.set_defaults(func=cmd_gains)
    for name, fn, helptext in (("tune", cmd_tune, "Optuna search of the gains (Dask runs)"),
                               ("sweep", cmd_sweep, "Monte Carlo robustness sweep (Dask runs)")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("experiment", help="experiment file with an optional [" + name + "] table")
        p.add_argument("--out", help=f"output folder (default: out/{name}/<experiment name>)")
        p.add_argument("--scheduler", help="address of a running Dask scheduler "
                                           "(default: a LocalCluster on this machine)")
        p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        if name == "tune":
            p.add_argument("--trials", type=int, help="override [tune] trials")
            p.add_argument("--throughput", action="store_true",
                           help="measure trials/s with 1 and 2 local workers instead")
        p.set_defaults(func=fn)
