"""modelgen command line: `modelgen build` and `modelgen check`.

Exit codes: 0 success, 2 bad input (SpecError, failed property), 1 internal failure.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import __version__
from .errors import SpecError

DEFAULT_ROBOTS = Path(__file__).resolve().parents[1] / "robots"
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "generated"


def _specs(args_specs):
    if args_specs:
        return [Path(s) for s in args_specs]
    specs = sorted(DEFAULT_ROBOTS.glob("*.toml"))
    if not specs:
        raise SpecError(DEFAULT_ROBOTS, None, "no robot specs found")
    return specs


def cmd_build(args) -> int:
    from .derive import derive
    from .emit import build, render
    from .spec import load_spec

    out = Path(args.out)
    # Validate and render every spec first, so one bad spec writes nothing at all.
    rendered = []
    for path in _specs(args.specs):
        t0 = time.perf_counter()
        spec = load_spec(path)
        deriv = derive(spec)
        files = render(spec, deriv)
        rendered.append((spec, files, time.perf_counter() - t0))
    for spec, files, seconds in rendered:
        target = build(spec, out, files=files)
        print(f"{spec.name}: n={spec.n} p={spec.p} -> {target} "
              f"({len(files)} files, generated in {seconds:.2f} s)")
        rank = spec.parameter_set.rank if spec.parameter_set is not None else {}
        if rank:
            print(f"  base parameters: {rank['base']} of {rank['standard']} standard "
                  f"(greedy QR on {rank['samples']} seeded states, tolerance {rank['tolerance']:g}:"
                  f" smallest kept residual {rank['min_kept_residual']:.2g}, largest dropped "
                  f"{rank['max_dropped_residual']:.1g}); map in model.json")
    return 0


def cmd_check(args) -> int:
    from .check import run_checks
    from .derive import derive
    from .spec import load_spec

    failed = False
    for path in _specs(args.specs):
        spec = load_spec(path)
        deriv = derive(spec)
        print(f"{spec.name} ({path}): n = {spec.n} joints {list(spec.joints)}, p = {spec.p}")
        for prm in spec.parameters:
            print(f"  {prm.name}: true {prm.true:g}, initial {prm.initial:g}, "
                  f"bounds [{prm.bounds[0]:g}, {prm.bounds[1]:g}]")
        for res in run_checks(deriv, samples=args.samples, seed=args.seed):
            print(f"  [{'ok' if res.ok else 'FAIL'}] {res.name}: {res.detail}")
            if not res.ok:
                failed = True
                print(f"{path}: model.mass_matrix: property failed: {res.name}", file=sys.stderr)
    return 2 if failed else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="modelgen", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"modelgen {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="derive and emit C99 kernels into generated/<name>/")
    b.add_argument("specs", nargs="*", help="robot spec TOML files (default: robots/*.toml)")
    b.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default: generated/)")
    b.set_defaults(func=cmd_build)
    c = sub.add_parser("check", help="verify M symmetric/PD, Mdot-2C skew, regressor identity")
    c.add_argument("specs", nargs="*", help="robot spec TOML files (default: robots/*.toml)")
    c.add_argument("--samples", type=int, default=200, help="random states for numeric checks")
    c.add_argument("--seed", type=int, default=0, help="seed for the sampled states")
    c.set_defaults(func=cmd_check)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # internal failure
        print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
