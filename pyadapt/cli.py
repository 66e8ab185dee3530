"""pyadapt command line: simulate, reproduce, bench, faults, physical, gains, tune and sweep.

Exit codes: 0 success, 2 bad input or a diverged `simulate` run, 1 internal failure.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from modelgen.atomic import OutputError, atomic_dir
from modelgen.errors import SpecError

from pyadapt.controllers.base import INTEGRATORS
from pyadapt.studies.experiment import ExperimentError


DEFAULT_REPRODUCE_OUT = "out/reproduce"
MAX_BENCH_STEPS = 100_000_000


def _holds(*names):
    """Ownership test for atomic_dir: an earlier output of the same command."""
    return lambda folder: any((folder / name).is_file() for name in names)


def cmd_simulate(args) -> int:
    from pyadapt.studies.experiment import load_experiment, run_experiment, write_outputs

    exp = load_experiment(args.experiment)
    out = Path(args.out or Path("out") / Path(args.experiment).stem)

    def fill(tmp):
        result, metrics = run_experiment(exp, backend=args.backend, progress=not args.no_progress)
        metrics["diverged_reason"] = result.diverged_reason
        metrics["diverged_at"] = result.diverged_at
        write_outputs(tmp, exp, result, metrics)
        return metrics

    metrics = atomic_dir(out, fill, owned=_holds("metrics.json"), force=args.force,
                         what="not a pyadapt simulate output")
    model = exp.model()
    peak = ", ".join("—" if v is None else f"{v:.4f} {model.units(i)[0]}"
                     for i, v in enumerate(metrics["peak_error"]))
    print(f"{exp.label()}: peak error [{peak}], diverged={metrics['diverged']} -> {out}")
    if metrics["diverged"]:   # documented: exit 2, the outputs are kept for the diagnosis
        print(f"error: {args.experiment}: diverged at t = {metrics['diverged_at']:.4g} s: "
              f"{metrics['diverged_reason']}", file=sys.stderr)
        return 2
    return 0


def cmd_reproduce(args) -> int:
    from pyadapt.studies.reproduce import reproduce

    out = Path(args.out)
    if args.workers is not None and not 1 <= args.workers <= 256:
        raise ExperimentError("--workers", None, f"expected 1..256, got {args.workers}")
    if args.experiments:
        from pyadapt.studies.lab import reproduce_experiments
        out = Path(args.out if args.out != DEFAULT_REPRODUCE_OUT else "out/experiments")
        records = atomic_dir(out, lambda tmp: reproduce_experiments(
            tmp, backend=args.backend, quick=args.quick, workers=args.workers,
            progress=not args.no_progress), owned=_holds("experiments.json", "report.md"),
            force=args.force, what="not a pyadapt reproduce output")
        print(f"{len(records)} lab-twin runs -> {out / 'report.md'}")
        return 0
    results = atomic_dir(out, lambda tmp: reproduce(tmp, quick=args.quick, workers=args.workers,
                                                      progress=not args.no_progress,
                                                      backend=args.backend),
                         owned=_holds("results.json", "report.md"), force=args.force,
                         what="not a pyadapt reproduce output")
    paper = [c for c in results["cases"] if c["group"] == "paper"]
    twins = results["runs"] - len(results["cases"])
    extra = f" ({twins} noise-free twins measure the torque noise)" if twins else ""
    print(f"{len(results['cases'])} cases ({len(paper)} paper cases) from {results['runs']} runs"
          f"{extra} in {results['wall_seconds']:.0f} s -> {out / 'report.md'}")
    return 0


def cmd_bench(args) -> int:
    from pyadapt.studies.bench import dumps, format_serial_table, format_table, run_bench, run_serial_bench

    if args.steps > MAX_BENCH_STEPS:
        raise ExperimentError("--steps", None, f"at most {MAX_BENCH_STEPS} steps, got {args.steps}")
    if not args.python_seconds <= 1e5:
        raise ExperimentError("--python-seconds", None, f"at most 1e5 s, got {args.python_seconds}")
    if not args.baseline:
        for flag, given in (("--controller", args.controller),
                            ("--integrator", args.integrator)):
            if given is not None:
                raise ExperimentError(flag, None, "used only with --baseline")
    if args.against:
        from pyadapt.native.pinbench import BenchUnavailable, against_pinocchio, format_against
        from pyadapt.native.pinbench import dumps as dumps_against
        try:
            result = against_pinocchio(robots=tuple(args.robot or ("ur5", "panda")),
                                       progress=not (args.no_progress or args.json))
        except BenchUnavailable as exc:
            raise ExperimentError("--against", None, str(exc)) from None
        print(dumps_against(result) if args.json else format_against(result))
        return 0
    if args.baseline:
        from pyadapt.paths import REPO_ROOT
        from pyadapt.studies.baseline import BaselineUnavailable, CONTROLLERS, ROBOTS, \
            format_baseline, run_baseline
        robots = tuple(args.robot or ROBOTS)
        for robot in robots:
            if not (REPO_ROOT / "generated" / robot / f"{robot}_control.h").is_file():
                raise ExperimentError("--robot", None, f"{robot!r}: --baseline compares the "
                                      f"checkout's generated robots (generated/<name>/)")
        try:
            result = run_baseline(args.baseline, robots=robots,
                                  controllers=tuple(dict.fromkeys(args.controller
                                                                  or CONTROLLERS)),
                                  integrator=args.integrator or INTEGRATORS[0],
                                  progress=not (args.no_progress or args.json))
        except BaselineUnavailable as exc:
            raise ExperimentError("--baseline", None, str(exc)) from None
        print(dumps(result) if args.json else format_baseline(result))
        return 0
    if args.robot:
        from pyadapt.studies.gains import resolve_robot
        for robot in args.robot:       # a bundled name or an existing spec file (exit 2)
            resolve_robot(robot, "--robot")
    if args.march:
        from pyadapt.native.bindings import march_flags
        try:
            march_flags(args.march)
        except ValueError as exc:
            raise ExperimentError("--march", None, str(exc)) from None
    if args.forms:
        from pyadapt.studies.bench import FORM_ROBOTS, format_forms_table, run_forms_bench
        if args.march:
            raise ExperimentError("--march", None, "not used with --forms (the forms are "
                                  "compared in the default build)")
        if args.steps < 1000:
            raise ExperimentError("--steps", None, "need at least 1000 steps")
        result = run_forms_bench(robots=tuple(args.robot or FORM_ROBOTS),
                                 steps=min(args.steps, 20_000),
                                 progress=not (args.no_progress or args.json))
        print(dumps(result) if args.json else format_forms_table(result))
        return 0
    if args.serial:
        if args.steps < 1000:
            raise ExperimentError("--steps", None, "need at least 1000 steps")
        result = run_serial_bench(steps=min(args.steps, 20_000),
                                  progress=not (args.no_progress or args.json), march=args.march)
        print(dumps(result) if args.json else format_serial_table(result))
        return 0

    if args.steps < 1000 or args.python_seconds <= 0:
        raise ExperimentError("--steps/--python-seconds", None,
                              "need at least 1000 steps and a positive Python duration")
    result = run_bench(steps=args.steps, python_seconds=args.python_seconds,
                       robots=tuple(args.robot or ("planar2", "carleton")),
                       progress=not (args.no_progress or args.json), march=args.march)
    print(dumps(result) if args.json else format_table(result))
    return 0


def cmd_faults(args) -> int:
    import json

    from pyadapt.studies.faults import CONTROLLERS, DURATIONS, KINDS, ROBOTS, campaign_episodes, format_table, \
        run_campaign

    from pyadapt.studies.gains import resolve_robot

    choices = {"--controller": (args.controller, CONTROLLERS), "--fault": (args.fault, tuple(KINDS))}
    for flag, (given, allowed) in choices.items():
        bad = [g for g in given or () if g not in allowed]
        if bad:
            raise ExperimentError(flag, None, f"unknown {bad[0]!r} (allowed: {', '.join(allowed)})")
    if args.samples and any(s < 1 for s in args.samples):
        raise ExperimentError("--samples", None, "fault durations must be at least 1 sample")
    robots = tuple(resolve_robot(r, "--robot") for r in args.robot or ROBOTS)  # names or specs
    episodes = campaign_episodes(robots=robots,
                                 controllers=tuple(args.controller or CONTROLLERS),
                                 kinds=tuple(args.fault or KINDS),
                                 durations=tuple(args.samples or DURATIONS),
                                 joints=tuple(args.joints or ("0", "all")),
                                 integrator=args.integrator)
    rows = run_campaign(episodes, workers=args.workers,
                        progress=not (args.no_progress or args.json))
    print(json.dumps(rows, indent=1) if args.json else format_table(rows))
    return 0


def cmd_physical(args) -> int:
    import json

    from pyadapt.studies.physical_study import CONTROLLERS, ROBOTS, SETS, format_payload_table, format_table, \
        run_study

    choices = {"--robot": (args.robot, ROBOTS), "--controller": (args.controller, CONTROLLERS),
               "--parameters": (args.parameters, SETS)}
    for flag, (given, allowed) in choices.items():
        bad = [g for g in given or () if g not in allowed]
        if bad:
            raise ExperimentError(flag, None, f"unknown {bad[0]!r} (allowed: {', '.join(allowed)})")
    duration = args.duration if args.duration is not None else (60.0 if args.payload else 300.0)
    if not duration > 10.0 + 2.0 * bool(args.payload) or not duration < 1e6:
        raise ExperimentError("--duration", None, f"must be above {10 + 2 * bool(args.payload)} s "
                              f"(the payload comes at 10 s), got {duration}")
    rows = run_study(tuple(args.robot or ROBOTS), tuple(args.controller or CONTROLLERS),
                     tuple(args.parameters or SETS), duration, args.workers,
                     progress=not (args.no_progress or args.json), payload=args.payload)
    table = format_payload_table if args.payload else format_table
    print(json.dumps(rows, indent=1) if args.json else table(rows))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="pyadapt", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="run one experiment TOML file")
    s.add_argument("experiment", help="experiment file (see experiments/)")
    s.add_argument("--out", help="output folder (default: out/<experiment name>)")
    s.add_argument("--backend", default="python", choices=["python", "c"],
                   help="python reference or the generated C core (sampled mode)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.add_argument("--force", action="store_true",
                   help="replace an existing --out folder that is not a simulate output")
    s.set_defaults(func=cmd_simulate)
    r = sub.add_parser("reproduce", help="the paper's simulation study -> report.md, results.json")
    r.add_argument("--out", default=DEFAULT_REPRODUCE_OUT,
                   help="output folder (default: out/reproduce, or out/experiments)")
    r.add_argument("--experiments", action="store_true",
                   help="the experimental comparison on the Carleton lab twin instead")
    r.add_argument("--quick", action="store_true",
                   help="sampled mode only, short runs (for tests and a first look)")
    r.add_argument("--workers", type=int, default=None, help="parallel processes (default: 2)")
    r.add_argument("--backend", default="python", choices=["python", "c"],
                   help="run the sampled-mode cases on the C core (continuous mode: Python)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--force", action="store_true",
                   help="replace an existing --out folder that is not a reproduce output")
    r.set_defaults(func=cmd_reproduce)
    b = sub.add_parser("bench", help="C step times (median/p99/max) and closed-loop C vs Python")
    b.add_argument("--json", action="store_true", help="print JSON instead of a table")
    b.add_argument("--steps", type=int, default=1_000_000, help="timed steps per controller")
    b.add_argument("--python-seconds", type=float, default=100.0,
                   help="simulated seconds of the Python run (its time is scaled to 100 s)")
    b.add_argument("--robot", action="append",
                   help="robot(s) to benchmark: a bundled name or a spec path, repeatable "
                        "(default: planar2 and carleton with the paper's gains; other robots "
                        "run their experiments/<robot>_<controller>.toml, else their "
                        "model-based gains; with --against pinocchio: ur5 and panda, or any "
                        "bundled URDF robot)")
    b.add_argument("--against", choices=["pinocchio"],
                   help="each generated model kernel against its Pinocchio counterpart: "
                        "instructions per call (callgrind) and time per call")
    b.add_argument("--forms", action="store_true",
                   help="the looped per-link form against the straight-line one: per serial "
                        "robot (default: the bundled ones and the checkout's 8- and 12-joint "
                        "test arms) and kernel, operation counts, the form the rule picks and "
                        "the step times with each")
    b.add_argument("--serial", action="store_true",
                   help="the serial robots instead: Panda build time, UR5/Panda step times "
                        "(experiment files), UR5 inverse dynamics vs Pinocchio rnea")
    b.add_argument("--baseline", metavar="REV",
                   help="controller steps of this checkout against those of git commit REV, "
                        "built alike and run alternately (--robot: generated robots, default "
                        "ur5 and panda; --controller, default lee-khalil and craig; "
                        "--integrator)")
    b.add_argument("--controller", action="append", choices=["lee-khalil", "craig", "ekf"],
                   help="with --baseline: the controller(s) (default: lee-khalil and craig)")
    b.add_argument("--integrator", choices=INTEGRATORS,
                   help="with --baseline: the controllers' integrator (default: rk4)")
    b.add_argument("--march", metavar="CPU", help="also time the steps built with -march=CPU "
                   "(e.g. x86-64-v3: AVX2 + FMA), side by side with the default build")
    b.add_argument("--no-progress", action="store_true", help="no progress bars")
    b.set_defaults(func=cmd_bench)
    f = sub.add_parser("faults", help="sensor-fault campaign: every controller against its clean "
                       "twin (recovery within 0.5 s, error back within 2 s)")
    f.add_argument("--robot", action="append", help="robot(s): a bundled name or a spec path "
                   "(the bundled experiment file's gains where there is one, else the model-based "
                   "ones) (default: planar2, carleton, arm3, ur5)")
    f.add_argument("--controller", action="append", help="controller(s) (default: all three)")
    f.add_argument("--fault", action="append", help="fault kind(s): nan, +inf, -inf, +1e300, "
                   "-1e300, stuck, jump+1000, jump+1 (default: all)")
    f.add_argument("--samples", action="append", type=int,
                   help="fault duration(s) in samples (default: 1, 10, 100, 1000)")
    f.add_argument("--joints", action="append", choices=["0", "all"],
                   help="the faulty sensors: the first joint's or all (default: both)")
    f.add_argument("--integrator", choices=INTEGRATORS, default=INTEGRATORS[0],
                   help="how the controllers advance over a sample (experiment files' "
                   "`integrator`)")
    f.add_argument("--workers", type=int, default=2, help="parallel processes (default: 2)")
    f.add_argument("--json", action="store_true", help="one JSON row per episode")
    f.add_argument("--no-progress", action="store_true", help="no progress bar")
    f.set_defaults(func=cmd_faults)
    ph = sub.add_parser("physical", help="base vs physically consistent parameters on the UR5 "
                        "and Panda under the settings that drift (pyadapt/studies/physical_study.py)")
    ph.add_argument("--robot", action="append", help="ur5 and/or panda (default: both)")
    ph.add_argument("--controller", action="append", help="controller(s) (default: all three)")
    ph.add_argument("--parameters", action="append", help="physical and/or base (default: both)")
    ph.add_argument("--duration", type=float, default=None,
                    help="seconds per run (default 300; 60 with --payload)")
    ph.add_argument("--payload", action="store_true", help="the experiment files' gains with a "
                    "2 kg payload on the last link at t = 10 s (plant only)")
    ph.add_argument("--workers", type=int, default=2, help="parallel processes (default: 2)")
    ph.add_argument("--json", action="store_true", help="one JSON row per run")
    ph.add_argument("--no-progress", action="store_true", help="no progress bar")
    ph.set_defaults(func=cmd_physical)
    from pyadapt.studies.commands import add_parsers   # gains, tune, sweep
    add_parsers(sub)
    from modelgen.cli import with_defaults
    with_defaults(parser, sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ExperimentError, SpecError, OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        if os.environ.get("PYADAPT_DEBUG"):
            import traceback
            traceback.print_exc()
        print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
