"""modelgen command line: `modelgen build` and `modelgen check`.

Exit codes: 0 success, 2 bad input (SpecError, unusable output folder, failed property),
1 internal failure.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from . import untrusted
from .version import __version__
from .atomic import OutputError
from .errors import SpecError

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ROBOTS = REPO / "robots"
BUNDLED_OUT = REPO / "generated"     # where the bundled robots' committed C lives
DEFAULT_OUT = "generated"            # relative to the current folder


def _specs(args_specs):
    if args_specs:
        return [Path(s) for s in args_specs]
    specs = sorted(DEFAULT_ROBOTS.glob("*.toml"))
    if not specs:
        raise SpecError(DEFAULT_ROBOTS, None, "no robot specs found")
    return specs


def _stage_key(spec_kind):
    return {"mass-matrix": "model.mass_matrix", "serial": "model.links",
            "urdf": "model.file"}.get(spec_kind, "model")


def load_and_derive(path, budget):
    """Load, derive and check regularity within the time budget (SpecError naming the key of
    the stage that ran out)."""
    from .derivation import derive
    from .specs import load_spec

    stage = "model"
    try:
        with untrusted.deadline(budget):
            spec = load_spec(path)
            stage = _stage_key(spec.kind)
            return spec, derive(spec)
    except untrusted.BudgetExceeded:
        raise SpecError(path, stage, f"the derivation exceeded its budget of {budget:g} s "
                        "(--budget SECONDS; README: Untrusted input)") from None
    except RecursionError:
        raise SpecError(path, stage, "the model is nested too deeply to derive") from None


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _bundled_conflict(spec, target: Path) -> bool:
    """A bundled robot's committed folder about to be overwritten from another spec."""
    bundled = DEFAULT_ROBOTS / f"{spec.name}.toml"
    return (bundled.is_file() and _same_file(target.parent, BUNDLED_OUT)
            and not _same_file(spec.path, bundled))


def cmd_build(args) -> int:
    from .emit import build, render

    out = Path(args.out)
    # Validate and render every spec first, so one bad spec writes nothing at all.
    rendered, names = [], {}
    for path in _specs(args.specs):
        t0 = time.perf_counter()
        spec, deriv = load_and_derive(path, args.budget)
        if spec.name in names:
            raise SpecError(path, "name", f"{spec.name!r} is also the name of "
                            f"{names[spec.name]}: one build cannot write two robots into "
                            f"{out / spec.name}")
        names[spec.name] = path
        try:
            with untrusted.deadline(args.budget):
                files = render(spec, deriv)
        except untrusted.BudgetExceeded:
            raise SpecError(path, _stage_key(spec.kind), f"emitting the C code exceeded the "
                            f"budget of {args.budget:g} s (--budget SECONDS)") from None
        rendered.append((spec, files, time.perf_counter() - t0))
    for spec, _, _ in rendered:
        if not args.force and _bundled_conflict(spec, out / spec.name):
            raise OutputError(out / spec.name, f"is the bundled robot {spec.name!r}, generated "
                              f"from {DEFAULT_ROBOTS / (spec.name + '.toml')}, not from "
                              f"{spec.path}; choose another name or --out, or use --force")
    for spec, files, seconds in rendered:
        target = build(spec, out, files=files, force=args.force)
        print(f"{spec.name}: n={spec.n} p={spec.p} -> {target} "
              f"({len(files)} files, generated in {seconds:.2f} s)")
        for note in getattr(spec.chain, "notes", ()):
            print(f"  note: {note}")
        rank = spec.parameter_set.rank if spec.parameter_set is not None else {}
        if rank:
            print(f"  base parameters: {rank['base']} of {rank['standard']} standard "
                  f"(greedy QR on {rank['samples']} seeded states, tolerance {rank['tolerance']:g}:"
                  f" smallest kept residual {rank['min_kept_residual']:.2g}, largest dropped "
                  f"{rank['max_dropped_residual']:.1g}); map in model.json")
    return 0


def cmd_check(args) -> int:
    from .check import run_checks

    if args.seed < 0:
        raise SpecError("--seed", None, f"expected a non-negative integer, got {args.seed}")
    if not 1 <= args.samples <= 100_000:
        raise SpecError("--samples", None, f"expected 1..100000 random states, got {args.samples}")
    failed = False
    for path in _specs(args.specs):
        spec, deriv = load_and_derive(path, args.budget)
        print(f"{spec.name} ({path}): n = {spec.n} joints {list(spec.joints)}, p = {spec.p}")
        for note in getattr(spec.chain, "notes", ()):
            print(f"  note: {note}")
        for prm in spec.parameters:
            print(f"  {prm.name}: true {prm.true:g}, initial {prm.initial:g}, "
                  f"bounds [{prm.bounds[0]:g}, {prm.bounds[1]:g}]")
        for res in run_checks(deriv, samples=args.samples, seed=args.seed):
            print(f"  [{'ok' if res.ok else 'FAIL'}] {res.name}: {res.detail}")
            if not res.ok:
                failed = True
                key = res.key or _stage_key(spec.kind)
                print(f"{path}: {key}: property failed: {res.name} ({res.detail})",
                      file=sys.stderr)
    return 2 if failed else 0


def _budget(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not value > 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return value


class HelpFormatter(argparse.HelpFormatter):
    """`--help` gives an option's default after its text, unless the text already names it or
    there is none to give (None, a flag's False)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if (not action.option_strings or "default" in text or action.default is None
                or action.default is False or action.default == argparse.SUPPRESS):
            return text
        return f"{text} (default: %(default)s)"


def with_defaults(parser, sub):
    """Every (sub)command's --help shows the defaults (HelpFormatter)."""
    for p in (parser, *sub.choices.values()):
        p.formatter_class = HelpFormatter


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="modelgen", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"modelgen {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    budget_help = (f"time budget per spec in seconds for loading and deriving (default "
                   f"{untrusted.DERIVATION_SECONDS:g})")
    b = sub.add_parser("build", help="derive and emit C99 kernels into generated/<name>/")
    b.add_argument("specs", nargs="*", help="robot spec TOML files (default: the bundled "
                   "robots/*.toml)")
    b.add_argument("--out", default=DEFAULT_OUT,
                   help="output folder (default: ./generated of the current folder)")
    b.add_argument("--force", action="store_true",
                   help="replace folders modelgen did not write, or a bundled robot's folder "
                        "from another spec")
    b.add_argument("--budget", type=_budget, default=untrusted.DERIVATION_SECONDS,
                   help=budget_help)
    b.set_defaults(func=cmd_build)
    c = sub.add_parser("check", help="verify M symmetric/PD, Mdot-2C skew, regressor identity")
    c.add_argument("specs", nargs="*", help="robot spec TOML files (default: robots/*.toml)")
    c.add_argument("--samples", type=int, default=200, help="random states for numeric checks")
    c.add_argument("--seed", type=int, default=0, help="seed for the sampled states")
    c.add_argument("--budget", type=_budget, default=untrusted.DERIVATION_SECONDS,
                   help=budget_help)
    c.set_defaults(func=cmd_check)
    with_defaults(parser, sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (SpecError, OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # internal failure
        print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
