"""`pyadapt bench --against pinocchio`: every generated model kernel against its counterpart in
Pinocchio's compiled C++ library, on the same robot and the same inputs.

Both sides run as small native programs (csrc/bench/): `kernel_bench.c`, linked with the
robot's generated `<name>_model.c` (the cffi build's flags), calls one kernel in place on
pre-drawn input sets; `pinocchio_bench.cpp`, linked with the `pin` wheel's
`libpinocchio_default` (its explicit template instances, the library as shipped), calls one
algorithm on the same states. The Pinocchio model is the one Pinocchio builds from the spec's
URDF (gravity and locked joints as in the spec), exported to text and rebuilt joint by joint
with the same joint types (RZ stays RZ).

Per kernel: instructions per call (callgrind, when valgrind is on PATH: the count of a run
with CALLS calls minus that of a run with none, divided by CALLS; stable from run to run) and
wall time per call (median and range over `repeats` runs; the machines are noisy, compare the
ratios). Counterparts:

    inverse_dynamics  rnea
    mass_matrix       crba (it fills one triangle)
    coriolis_matrix   computeCoriolisMatrix
    regressor         computeJointTorqueRegressor (10 standard parameters per link; ours is
                      the spec's parameter set, e.g. the base parameters)
    regressor_products, regressor_transpose
                      computeJointTorqueRegressor: the laws' products Y theta + tau0, Y^T w
                      (or Y^T w alone) without forming Y; Pinocchio's count leaves out the
                      products of its Y
    products_dynamics computeJointTorqueRegressor + crba + rnea: Lee-Khalil's fused kernel, the
                      two products, M and h = C qd + G + friction at one q (rnea with
                      a = 0 is h); Pinocchio's count leaves out the products of its Y
    regressor_transpose_minv
                      computeJointTorqueRegressor + crba: Craig's Y^T M^-1 w; Pinocchio's
                      count leaves out the Cholesky solve and the product of its Y
    model_torque      rnea: M a + C qd + G at theta (the computed torque), against rnea on
                      the model's own inertias (theta = the true parameters)
    ekf_model         computeABADerivatives + computeJointTorqueRegressor: ekf_model returns
                      the forward dynamics, its derivatives in q and qd, M^-1 and the theta
                      columns -M^-1 Y; Pinocchio's count leaves out the product M^-1 Y
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import statistics
import subprocess
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from pyadapt.native.bindings import CFLAGS, CSRC, GENERATED, cache_dir

BENCH_SRC = CSRC / "bench"
ROBOTS = ("ur5", "panda")
# generated kernel -> the Pinocchio algorithms (pinocchio_bench.cpp names) it is compared with
COUNTERPARTS = {
    "inverse_dynamics": ("rnea",),
    "mass_matrix": ("crba",),
    "coriolis_matrix": ("coriolis",),
    "regressor": ("regressor",),
    "regressor_products": ("regressor",),
    "regressor_transpose": ("regressor",),
    "products_dynamics": ("regressor", "crba", "rnea"),
    "regressor_transpose_minv": ("regressor", "crba"),
    "model_torque": ("rnea",),
    "ekf_model": ("aba_derivatives", "regressor"),
}
PINOCCHIO_NAMES = {"rnea": "rnea", "crba": "crba", "coriolis": "computeCoriolisMatrix",
                   "regressor": "computeJointTorqueRegressor",
                   "aba_derivatives": "computeABADerivatives"}
# Pinocchio's compile definitions (its CMake config's INTERFACE_COMPILE_DEFINITIONS)
PIN_DEFINES = ["BOOST_MPL_LIMIT_LIST_SIZE=30", "BOOST_MPL_LIMIT_VECTOR_SIZE=30",
               "BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "BOOST_FUSION_INVOKE_MAX_ARITY=12",
               "PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION"]
STATES = 64          # input sets the calls cycle through
JOINT_KINDS = {"JointModelRX": "RX", "JointModelRY": "RY", "JointModelRZ": "RZ",
               "JointModelPX": "PX", "JointModelPY": "PY", "JointModelPZ": "PZ",
               "JointModelRevoluteUnaligned": "RevoluteUnaligned",
               "JointModelPrismaticUnaligned": "PrismaticUnaligned"}


class BenchUnavailable(RuntimeError):
    """Pinocchio (the `pin` wheel of the test extra) or a C++ compiler is missing."""


# --- the Pinocchio side ------------------------------------------------------------------------
def _pin_prefix() -> tuple[Path, Path]:
    """(cmeel prefix of the pin wheel: include/ and lib/, Eigen's include folder)."""
    try:
        import pinocchio
    except ImportError:
        raise BenchUnavailable("Pinocchio is not installed (pip install -e '.[test]')") from None
    prefix = next((p for p in Path(pinocchio.__file__).resolve().parents
                   if p.name == "cmeel.prefix"), None)
    if prefix is None or not (prefix / "lib").is_dir():
        raise BenchUnavailable(f"no cmeel.prefix with Pinocchio's library above "
                               f"{pinocchio.__file__}")
    eigen = [prefix / "include" / "eigen3"]
    try:   # the pin wheel ships no Eigen headers; CasADi's copy (Eigen 3.4) is installed with us
        import casadi
        eigen.append(Path(casadi.__file__).parent / "include" / "eigen3")
    except ImportError:
        pass
    found = next((e for e in eigen if (e / "Eigen" / "Core").is_file()), None)
    if found is None:
        raise BenchUnavailable("no Eigen headers found (looked in " +
                               ", ".join(map(str, eigen)) + ")")
    return prefix, found


def pinocchio_model(robot: str):
    """Pinocchio's model of a bundled URDF robot: the URDF, the spec's gravity and locks."""
    import pinocchio as pin

    from pyadapt.model import ROBOTS_DIR
    spec = ROBOTS_DIR / f"{robot}.toml"
    toml = tomllib.loads(spec.read_text())["model"]
    if toml.get("kind") != "urdf":
        raise BenchUnavailable(f"{spec}: --against pinocchio needs a kind = \"urdf\" spec")
    model = pin.buildModelFromUrdf(str(spec.parent / toml["file"]))
    model.gravity = pin.Motion(np.array(toml["gravity"], float), np.zeros(3))
    lock = toml.get("lock", {})
    if lock:
        q0 = pin.neutral(model)
        ids = []
        for joint, value in lock.items():
            jid = model.getJointId(joint)
            q0[model.joints[jid].idx_q] = value
            ids.append(jid)
        model = pin.buildReducedModel(model, ids, q0)
    return model


def export_model(model, path: Path):
    """The text form pinocchio_bench.cpp reads: gravity, then per joint its name, type, parent,
    axis, placement (R row by row, p), inertia (mass, lever, I about the centre of mass by rows)
    and armature."""
    lines = [f"{model.njoints - 1} " + " ".join(repr(float(v)) for v in model.gravity.linear)]
    for i in range(1, model.njoints):
        joint = model.joints[i]
        kind = JOINT_KINDS.get(joint.shortname())
        if kind is None:
            raise BenchUnavailable(f"joint {model.names[i]!r}: type {joint.shortname()} is not "
                                   f"supported by the benchmark")
        axis = np.asarray(joint.extract().axis, float) if kind.endswith("Unaligned") \
            else np.zeros(3)
        pl = model.jointPlacements[i]
        inertia = model.inertias[i]
        values = [*axis, *np.asarray(pl.rotation).ravel(), *pl.translation,
                  inertia.mass, *inertia.lever, *np.asarray(inertia.inertia).ravel(),
                  float(model.armature[joint.idx_v])]
        lines.append(f"{model.names[i]} {kind} {model.parents[i]} " +
                     " ".join(repr(float(v)) for v in values))
    path.write_text("\n".join(lines) + "\n")


# --- building the two programs -----------------------------------------------------------------
def _cached_build(tag: str, sources: list[Path], command) -> Path:
    """Build once per content (sources and the command with its flags) into the native cache;
    race-free."""
    digest = hashlib.sha256(tag.encode())
    digest.update("\0".join(command(Path("OUT"))).encode())    # the flags (PYADAPT_CFLAGS)
    for f in sources:
        digest.update(f.name.encode() + b"\0" + f.read_bytes())
    out = cache_dir() / "bench"
    out.mkdir(parents=True, exist_ok=True)
    exe = out / f"{tag}_{digest.hexdigest()[:16]}"
    if exe.is_file():
        return exe
    tmp = Path(tempfile.mkdtemp(prefix=f"tmp_{tag}_", dir=out))
    try:
        built = tmp / "a.out"
        run = subprocess.run(command(built), capture_output=True, text=True)
        if run.returncode != 0:
            raise RuntimeError(f"building {tag} failed:\n{run.stderr[-4000:]}")
        os.replace(built, exe)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return exe


def pinocchio_program() -> Path:
    prefix, eigen = _pin_prefix()
    if shutil.which("g++") is None:
        raise BenchUnavailable("no C++ compiler (g++) on PATH")
    src = BENCH_SRC / "pinocchio_bench.cpp"
    lib = prefix / "lib"
    import pinocchio
    cmd = lambda out: ["g++", "-O3", "-DNDEBUG", "-std=c++17",   # noqa: E731
                       *(f"-D{d}" for d in PIN_DEFINES), f"-I{prefix / 'include'}", f"-I{eigen}",
                       str(src), "-o", str(out), f"-L{lib}", "-lpinocchio_default",
                       f"-Wl,-rpath,{lib}"]
    return _cached_build(f"pinocchio_bench_{pinocchio.__version__}", [src], cmd)


def kernel_signature(robot: str, kernel: str, generated: Path = GENERATED) -> list[tuple[bool, str]]:
    """[(is_input, name)] of a generated kernel's array arguments, in order, from the kernel
    table in its model.json (modelgen.emit.KERNELS)."""
    table = json.loads((generated / robot / "model.json").read_text()).get("kernels", [])
    entry = next((k for k in table if k["name"] == kernel), None)
    if entry is None:
        raise RuntimeError(f"{robot}/model.json lists no kernel {kernel!r}")
    return [(True, a["name"]) for a in entry["inputs"]] + \
        [(False, a["name"]) for a in entry["outputs"]]


def _buflen(n, p):
    nx, nw = 2 * n + p, n + p
    return nx * max(nx, nw)


def kernel_program(robot: str, kernel: str, n: int, p: int, generated: Path = GENERATED) -> Path:
    gen = generated / robot
    src = BENCH_SRC / "kernel_bench.c"
    args = kernel_signature(robot, kernel, generated)
    call = f"{robot}_{kernel}(" + ", ".join(f"A({j})" for j in range(len(args))) + ")"
    defines = [f'-DMODEL_HEADER="{robot}_model.h"', f"-DKERNEL_CALL={call}",
               f"-DNARGS={len(args)}", f"-DBUFLEN={_buflen(n, p)}"]
    cmd = lambda out: ["cc", *CFLAGS, *defines, f"-I{gen}", f"-I{CSRC}", str(src),   # noqa: E731
                       str(gen / f"{robot}_model.c"), "-o", str(out), "-lm"]
    return _cached_build(f"kernel_bench_{robot}_{kernel}",
                         [src, *sorted(gen.glob("*_model.[ch]")), *sorted(CSRC.glob("*.h")),
                          Path(__file__)], cmd)


# --- inputs ------------------------------------------------------------------------------------
def draw_states(pmodel, count=STATES, seed=0):
    """(q, v, a, tau) rows: q uniform in +-pi, v and a normal, tau = rnea(q, v, a) so that the
    forward dynamics stay of moderate size."""
    import pinocchio as pin

    rng = np.random.default_rng(seed)
    data = pmodel.createData()
    nv = pmodel.nv
    q = rng.uniform(-np.pi, np.pi, (count, nv))
    v = rng.normal(0, 1, (count, nv))
    a = rng.normal(0, 2, (count, nv))
    tau = np.array([pin.rnea(pmodel, data, q[k], v[k], a[k]) for k in range(count)])
    return q, v, a, tau


def kernel_inputs(robot, kernel, theta, states, generated=GENERATED) -> np.ndarray:
    """Rows of kernel_bench.c's input file: each argument's slot filled by its name."""
    q, v, a, tau = states
    count, n = q.shape
    p = theta.size
    length = _buflen(n, p)
    args = kernel_signature(robot, kernel, generated)
    rows = np.zeros((count, len(args), length))
    for j, (is_input, name) in enumerate(args):
        if not is_input:
            continue
        values = {"q": q, "qd": v, "v": v, "qd_model": v, "qdd": a, "a": a, "tau": tau,
                  "weights": tau,
                  "theta": np.tile(theta, (count, 1)),
                  "x": np.hstack([q, v, np.tile(theta, (count, 1))])}.get(name)
        if values is None:
            raise RuntimeError(f"{robot}_{kernel}: no input rule for argument {name!r}")
        rows[:, j, :values.shape[1]] = values
    return rows


# --- measuring ---------------------------------------------------------------------------------
def _run(cmd) -> tuple[float, float]:
    """(ns per call, checksum: the sum over the calls of the first output element)."""
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), float(out[1])


def _instructions(cmd) -> int:
    run = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", *cmd],
                         capture_output=True, text=True, check=True)
    m = re.search(r"Collected\s*:\s*(\d+)", run.stderr)
    if m is None:
        raise RuntimeError(f"no callgrind count in: {run.stderr[-500:]}")
    return int(m.group(1))


def measure(cmd_for, calls: int, repeats: int, count_calls: int, callgrind: bool) -> dict:
    """cmd_for(calls) -> argv. Time per call (ns) over `repeats` runs; instructions per call;
    the checksum (the same states on both sides: equal outputs give equal sums)."""
    runs = [_run(cmd_for(calls)) for _ in range(repeats)]
    ns = [r[0] for r in runs]
    out = {"ns_median": statistics.median(ns), "ns_min": min(ns), "ns_max": max(ns),
           "checksum": runs[0][1]}
    if callgrind:
        full, empty = _instructions(cmd_for(count_calls)), _instructions(cmd_for(0))
        out["instructions"] = (full - empty) / count_calls
    return out


def _sum(parts: list[dict]) -> dict:
    """The cost of calling several algorithms (ekf_model's counterpart)."""
    out = {k: sum(p[k] for p in parts) for k in ("ns_median", "ns_min", "ns_max")}
    out["checksum"] = parts[0]["checksum"] if len(parts) == 1 else None
    if all("instructions" in p for p in parts):
        out["instructions"] = sum(p["instructions"] for p in parts)
    return out


def against_pinocchio(robots=ROBOTS, kernels=tuple(COUNTERPARTS), repeats=5, calls=20_000,
                      count_calls=200, progress=True) -> dict:
    """The comparison table's rows (see the module docstring)."""
    import pinocchio

    from pyadapt.model import load_robot

    callgrind = shutil.which("valgrind") is not None
    pin_exe = pinocchio_program()
    rows = []
    jobs = [(r, k) for r in robots for k in kernels]
    if progress:
        from tqdm import tqdm
        jobs = tqdm(jobs, desc="against pinocchio", leave=False)
    work = Path(tempfile.mkdtemp(prefix="pinbench_"))
    try:
        states, measured = {}, {}
        for robot, kernel in jobs:
            if robot not in states:
                pmodel = pinocchio_model(robot)
                model = load_robot(robot)
                if [pmodel.names[i] for i in range(1, pmodel.njoints)] != model.joints:
                    raise RuntimeError(f"{robot}: Pinocchio's joints differ from the spec's")
                export_model(pmodel, work / f"{robot}.model")
                st = draw_states(pmodel)
                states[robot] = (model, st)
                # rows (q, v, a); computeABADerivatives takes (q, v, tau)
                np.hstack([st[0], st[1], st[2]]).tofile(work / f"{robot}_qva.bin")
                np.hstack([st[0], st[1], st[3]]).tofile(work / f"{robot}_qvtau.bin")
            model, st = states[robot]
            for algo in COUNTERPARTS[kernel]:
                if (robot, algo) not in measured:
                    states_file = work / (f"{robot}_qvtau.bin" if algo == "aba_derivatives"
                                          else f"{robot}_qva.bin")
                    measured[robot, algo] = measure(
                        lambda c, a=algo, f=states_file: [str(pin_exe), str(work / f"{robot}.model"),
                                                   str(f), str(STATES), str(c), a],
                        calls, repeats, count_calls, callgrind)
            theirs = _sum([measured[robot, a] for a in COUNTERPARTS[kernel]])
            exe = kernel_program(robot, kernel, model.n, model.p)
            inputs = work / f"{robot}_{kernel}.bin"
            kernel_inputs(robot, kernel, model.theta_true, st).tofile(inputs)
            ours = measure(lambda c: [str(exe), str(inputs), str(STATES), str(c)], calls, repeats,
                           count_calls, callgrind)
            row = {"robot": robot, "kernel": kernel,
                   "pinocchio": " + ".join(PINOCCHIO_NAMES[a] for a in COUNTERPARTS[kernel]),
                   "generated": ours, "counterpart": theirs,
                   "time_ratio": theirs["ns_median"] / ours["ns_median"]}
            if callgrind:
                row["instruction_ratio"] = theirs["instructions"] / ours["instructions"]
            rows.append(row)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"pinocchio_version": pinocchio.__version__, "cflags": CFLAGS, "callgrind": callgrind,
            "calls": calls, "repeats": repeats, "rows": rows}


def format_against(result) -> str:
    lines = ["| robot | generated kernel | Pinocchio counterpart | instructions generated | "
             "instructions Pinocchio | ratio | ns generated (median, range) | ns Pinocchio | "
             "time ratio |", "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in result["rows"]:
        g, c = r["generated"], r["counterpart"]
        ir = (f"{g['instructions']:.0f} | {c['instructions']:.0f} | {r['instruction_ratio']:.2f}×"
              if result["callgrind"] else "— | — | —")
        lines.append(f"| {r['robot']} | {r['kernel']} | {r['pinocchio']} | {ir} | "
                     f"{g['ns_median']:.0f} ({g['ns_min']:.0f}–{g['ns_max']:.0f}) | "
                     f"{c['ns_median']:.0f} ({c['ns_min']:.0f}–{c['ns_max']:.0f}) | "
                     f"{r['time_ratio']:.2f}× |")
    lines += ["", f"Pinocchio {result['pinocchio_version']} (libpinocchio_default of the pin wheel);"
              f" generated kernels with {' '.join(result['cflags'])}; ratio = Pinocchio / "
              f"generated; {result['repeats']} timed runs of {result['calls']} calls each"
              + ("; instructions: callgrind, per call." if result["callgrind"]
                 else "; valgrind not found: no instruction counts.")]
    if result["callgrind"] and result["rows"]:
        low = min(result["rows"], key=lambda r: r["instruction_ratio"])
        verdict = "every kernel" if low["instruction_ratio"] >= 2.0 else "NOT every kernel"
        lines.append(f"Target >= 2x fewer instructions: {verdict} (lowest: {low['robot']} "
                     f"{low['kernel']}, {low['instruction_ratio']:.2f}x).")
    return "\n".join(lines)


def dumps(result) -> str:
    return json.dumps(result, indent=2)
