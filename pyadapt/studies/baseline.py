"""`pyadapt bench --baseline REV`: this checkout's controller steps against an earlier commit's,
side by side in one run (the machines drift by tens of per cent from day to day, so a ratio to a
figure measured on another day says little).

The earlier commit's `csrc/` and `generated/<robot>/` come out of git (`git archive`); both trees
are built the same way (the generated Makefile, -O3) and linked with the same driver,
csrc/bench/step_bench.c from this checkout (the step API has not changed since the issue was
filed). The two programs then run alternately, `repeats` times each: per robot and controller
the median and the spread (min-max) of the time per step, the ratio of the medians, and
whether the two computed the same torques; with valgrind present also the instructions per
step (callgrind, `--toggle-collect=<name>_<ctrl>_step`, CALLGRIND_STEPS steps), which do not
drift with the machine.
"""
from __future__ import annotations

import re
import shutil
import statistics
import subprocess
import tempfile
from pathlib import Path

from pyadapt.paths import REPO_ROOT

ROBOTS = ("ur5", "panda")
CONTROLLERS = ("lee-khalil", "craig")
KINDS = {"lee-khalil": "lk", "craig": "craig", "ekf": "ekf"}
STEPS = {"lee-khalil": 20_000, "craig": 20_000, "ekf": 2_000}
CALLGRIND_STEPS = {"lee-khalil": 2_000, "craig": 2_000, "ekf": 200}
DRIVER = REPO_ROOT / "csrc" / "bench" / "step_bench.c"


class BaselineUnavailable(RuntimeError):
    """The revision or a robot's generated code cannot be had (the message says why)."""


def _run(cmd, **kw):
    done = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if done.returncode != 0:
        raise BaselineUnavailable(f"{' '.join(map(str, cmd[:3]))} ...: "
                                  f"{(done.stderr or done.stdout).strip()[-400:]}")
    return done.stdout


def export_tree(rev: str, robots, dest: Path) -> Path:
    """csrc/ and generated/<robot>/ of commit `rev` under dest."""
    if not (REPO_ROOT / ".git").exists():
        raise BaselineUnavailable(f"{REPO_ROOT} is not a git checkout")
    try:
        _run(["git", "-C", str(REPO_ROOT), "rev-parse", "--verify", "--quiet",
              f"{rev}^{{commit}}"])
    except BaselineUnavailable:
        raise BaselineUnavailable(f"no commit {rev!r} in {REPO_ROOT}") from None
    paths = ["csrc", *(f"generated/{r}" for r in robots)]
    dest.mkdir(parents=True)
    archive = dest / "tree.tar"
    try:
        _run(["git", "-C", str(REPO_ROOT), "archive", "-o", str(archive), rev, *paths])
    except BaselineUnavailable as exc:
        raise BaselineUnavailable(f"commit {rev} lacks one of {', '.join(paths)}: {exc}") from None
    _run(["tar", "-xf", str(archive), "-C", str(dest)])
    return dest


def build_step(root: Path, robot: str, controller: str, out: Path,
               integrator: str = "rk4") -> Path:
    """The step_bench program of one robot, controller and integrator against the tree at
    root."""
    lib = out / f"lib_{robot}"
    if not (lib / f"lib{robot}_pyadapt.a").is_file():
        _run(["make", "-s", "-C", str(root / "generated" / robot), "CFLAGS=-O3",
              f"CSRC={root / 'csrc'}", f"BUILD={lib}"])
    kind = KINDS[controller]
    exe = out / f"step_{robot}_{kind}_{integrator}"
    _run(["gcc", "-std=c99", "-O3", f"-I{root / 'generated' / robot}", f"-I{root / 'csrc'}",
          f"-DCONTROL_HEADER=\"{robot}_control.h\"", f"-DDEFAULTS_HEADER=\"{robot}_defaults.h\"",
          f"-DROBOT_PREFIX={robot}", f"-DSTEP_PREFIX={robot}_{kind}",
          # the configs' own integrator is RK4 (commits before the field have no other)
          *([f"-DSTEP_INTEGRATOR=PA_INTEGRATOR_{integrator.upper()}"]
            if integrator != "rk4" else []),
          *(["-DRESET_WITH_REFERENCE"] if kind == "lk" else []), str(DRIVER),
          str(lib / f"lib{robot}_pyadapt.a"), "-lm", "-o", str(exe)])
    return exe


def _time(exe: Path, steps: int):
    us, status, checksum = _run([str(exe), str(steps)]).split()
    return float(us), int(status), checksum


def instructions(exe: Path, robot: str, controller: str, out: Path):
    """Instructions per step by callgrind (None without valgrind)."""
    if shutil.which("valgrind") is None:
        return None
    steps = CALLGRIND_STEPS[controller]
    done = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                           f"--toggle-collect={robot}_{KINDS[controller]}_step", str(exe),
                           str(steps)], capture_output=True, text=True)
    found = re.search(r"Collected\s*:\s*(\d+)", done.stderr)
    if done.returncode != 0 or not found:
        raise BaselineUnavailable(f"callgrind of {exe.name}: {done.stderr.strip()[-300:]}")
    return int(found.group(1)) / steps


def run_baseline(rev: str, robots=ROBOTS, controllers=CONTROLLERS, integrator: str = "rk4",
                 repeats: int = 7, progress: bool = True) -> dict:
    with tempfile.TemporaryDirectory(prefix="pyadapt_baseline_") as tmp:
        tmp = Path(tmp)
        old_root = export_tree(rev, robots, tmp / "baseline")
        if integrator != "rk4":
            for robot in robots:      # the config field, in the commit's generated header
                header = old_root / "generated" / robot / f"{robot}_control.h"
                if "int integrator;" not in header.read_text():
                    raise BaselineUnavailable(
                        f"--integrator {integrator}: commit {rev}'s {robot} controllers have "
                        f"no integrator field (RK4 only)")
        jobs = [(r, c) for r in robots for c in controllers]
        if progress:
            from tqdm import tqdm
            jobs = tqdm(jobs, desc=f"steps vs {rev}", unit="step")
        rows = []
        for robot, ctrl in jobs:
            exes = {"baseline": build_step(old_root, robot, ctrl, tmp / "baseline_build",
                                           integrator),
                    "now": build_step(REPO_ROOT, robot, ctrl, tmp / "now_build", integrator)}
            times = {k: [] for k in exes}
            runs = {}
            for _ in range(repeats):                  # alternate: drift hits both alike
                for key, exe in exes.items():
                    us, status, checksum = _time(exe, STEPS[ctrl])
                    times[key].append(us)
                    runs[key] = (status, checksum)
            med = {k: statistics.median(v) for k, v in times.items()}
            ins = {k: instructions(exe, robot, ctrl, tmp / f"{k}.cg") for k, exe in exes.items()}
            rows.append({"robot": robot, "controller": ctrl, "integrator": integrator,
                         "steps": STEPS[ctrl],
                         "repeats": repeats,
                         **{f"{k}_us_median": med[k] for k in exes},
                         **{f"{k}_us_spread": [min(v), max(v)] for k, v in times.items()},
                         "ratio": med["now"] / med["baseline"],
                         "same_torques": runs["now"][1] == runs["baseline"][1],
                         **{f"{k}_instructions": ins[k] for k in exes},
                         "instruction_ratio": (ins["now"] / ins["baseline"]
                                               if ins["now"] is not None else None),
                         "statuses": {k: runs[k][0] for k in exes}})
    return {"baseline": rev, "rows": rows}


def format_baseline(result: dict) -> str:
    w = max([7] + [len(r["robot"]) for r in result["rows"]])
    lines = [f"controller steps, this checkout against {result['baseline']} (alternating runs; "
             f"us per step, median [min-max])",
             f"{'robot':{w}} {'controller':11} {'integrator':10} {'baseline':>22} {'now':>22} "
             f"{'now/baseline':>12} "
             f"{'same torques':>12} {'instructions baseline':>21} {'now':>8} {'ratio':>6}"]
    for r in result["rows"]:
        cell = {k: f"{r[f'{k}_us_median']:.3f} [{r[f'{k}_us_spread'][0]:.2f}-"
                   f"{r[f'{k}_us_spread'][1]:.2f}]" for k in ("baseline", "now")}
        ins = (f" {r['baseline_instructions']:21.0f} {r['now_instructions']:8.0f} "
               f"{r['instruction_ratio']:6.3f}" if r["instruction_ratio"] is not None
               else "  (no valgrind)")
        lines.append(f"{r['robot']:{w}} {r['controller']:11} {r['integrator']:10} "
                     f"{cell['baseline']:>22} "
                     f"{cell['now']:>22} {r['ratio']:12.3f} {str(r['same_torques']):>12}{ins}")
    return "\n".join(lines)
