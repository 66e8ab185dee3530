"""pyadapt command line: simulate an experiment file, reproduce the paper's simulation study,
model-based gains, tuning and robustness sweeps.

Exit codes: 0 success, 2 bad input, 1 internal failure.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from modelgen.atomic import atomic_dir
from modelgen.errors import SpecError

from .experiment import ExperimentError


DEFAULT_REPRODUCE_OUT = "out/reproduce"


def cmd_simulate(args) -> int:
    from .experiment import load_experiment, run_experiment, write_outputs

    exp = load_experiment(args.experiment)
    out = Path(args.out or Path("out") / Path(args.experiment).stem)

    def fill(tmp):
        result, metrics = run_experiment(exp, backend=args.backend, progress=not args.no_progress)
        write_outputs(tmp, exp, result, metrics)
        return metrics

    metrics = atomic_dir(out, fill)
    peak = ", ".join("—" if v is None else f"{v:.4f}" for v in metrics["peak_error"])
    print(f"{exp.label()}: peak error [{peak}] rad, diverged={metrics['diverged']} -> {out}")
    return 0


def cmd_reproduce(args) -> int:
    from .reproduce import reproduce

    out = Path(args.out)
    if args.experiments:
        from .lab import reproduce_experiments
        out = Path(args.out if args.out != DEFAULT_REPRODUCE_OUT else "out/experiments")
        records = atomic_dir(out, lambda tmp: reproduce_experiments(
            tmp, backend=args.backend, quick=args.quick, workers=args.workers,
            progress=not args.no_progress))
        print(f"{len(records)} lab-twin runs -> {out / 'report.md'}")
        return 0
    results = atomic_dir(out, lambda tmp: reproduce(tmp, quick=args.quick, workers=args.workers,
                                                      progress=not args.no_progress,
                                                      backend=args.backend))
    paper = [c for c in results["cases"] if c["group"] == "paper"]
    print(f"{len(results['cases'])} cases ({len(paper)} paper cases) in "
          f"{results['wall_seconds']:.0f} s -> {out / 'report.md'}")
    return 0


def cmd_bench(args) -> int:
    from .bench import dumps, format_serial_table, format_table, run_bench, run_serial_bench

    if args.serial:
        if args.steps < 1000:
            raise ExperimentError("--steps", None, "need at least 1000 steps")
        result = run_serial_bench(steps=min(args.steps, 20_000),
                                  progress=not (args.no_progress or args.json))
        print(dumps(result) if args.json else format_serial_table(result))
        return 0

    if args.steps < 1000 or args.python_seconds <= 0:
        raise ExperimentError("--steps/--python-seconds", None,
                              "need at least 1000 steps and a positive Python duration")
    result = run_bench(steps=args.steps, python_seconds=args.python_seconds,
                       robots=tuple(args.robot or ("planar2", "carleton")),
                       progress=not (args.no_progress or args.json))
    print(dumps(result) if args.json else format_table(result))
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
    r.set_defaults(func=cmd_reproduce)
    b = sub.add_parser("bench", help="C step times (median/p99/max) and closed-loop C vs Python")
    b.add_argument("--json", action="store_true", help="print JSON instead of a table")
    b.add_argument("--steps", type=int, default=1_000_000, help="timed steps per controller")
    b.add_argument("--python-seconds", type=float, default=100.0,
                   help="simulated seconds of the Python run (its time is scaled to 100 s)")
    b.add_argument("--robot", action="append", choices=["planar2", "carleton"],
                   help="robot(s) to benchmark (default: both)")
    b.add_argument("--serial", action="store_true",
                   help="the serial robots instead: Panda build time, UR5/Panda step times "
                        "(experiment files), UR5 inverse dynamics vs Pinocchio rnea")
    b.add_argument("--no-progress", action="store_true")
    b.set_defaults(func=cmd_bench)
    from .studies_cli import add_parsers   # gains, tune, sweep
    add_parsers(sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ExperimentError, SpecError) as exc:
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
