"""Generated C: strict compilation, C == symbolic model, golden files, determinism."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import modelgen
from conftest import BIG, BUNDLED, slow_when
from pyadapt.model import load_robot
from pyadapt.paths import REPO_ROOT, ROBOTS_DIR
from pyadapt.native.bindings import ModelKernels

GENERATED = REPO_ROOT / "generated"
STRICT = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-Wdouble-promotion",
          "-Wfloat-equal"]
KERNELS = ["mass_matrix", "coriolis_matrix", "gravity", "bias", "regressor", "regressor_offset",
           "regressor_products", "regressor_transpose", "products_dynamics",
           "regressor_transpose_minv", "model_torque", "inverse_dynamics", "ekf_f", "ekf_jacobian",
           "ekf_noise_input"]

# the kernels that only combine others: their reference from the Python model's dense pieces
COMPOSED = {
    "regressor_products": lambda m, q, qd, v, a, th, w: np.concatenate(
        [m.regressor(q, qd, v, a) @ th + m.regressor_offset(q, qd, v, a),
         m.regressor(q, qd, v, a).T @ w]),
    "regressor_transpose": lambda m, q, qd, v, a, w: m.regressor(q, qd, v, a).T @ w,
    "products_dynamics": lambda m, q, qd, v, a, th, w, qm: np.concatenate(
        [m.regressor(q, qd, v, a) @ th + m.regressor_offset(q, qd, v, a),
         m.regressor(q, qd, v, a).T @ w, m.mass_matrix(q, th).ravel(), m.bias(q, qm, th)]),
    "regressor_transpose_minv": lambda m, q, qd, a, th, w: m.regressor(q, qd, qd, a).T @ np.linalg.solve(
        m.mass_matrix(q, th), w),
    "model_torque": lambda m, q, qd, a, th: m.mass_matrix(q, th) @ a + m.bias(q, qd, th),
}


@pytest.mark.parametrize("name,real", slow_when([(r, x) for r in BUNDLED for x in ("double", "float")],
                                               lambda c: c[0] in BIG or c[1] == "float" and c[0] != "planar2"))
def test_strict_compile(name, real, tmp_path):
    flags = [f"-D{name.upper()}_REAL_FLOAT"] if real == "float" else []
    for src in sorted((GENERATED / name).glob("*.c")):
        subprocess.run(["gcc", *STRICT, "-O2", *flags, f"-I{REPO_ROOT / 'csrc'}", "-c", str(src),
                        "-o", str(tmp_path / (src.stem + ".o"))], check=True)


@pytest.mark.parametrize("fixture", ["lift1", "pend1"])
def test_strict_compile_of_one_joint_robots(fixture, tmp_path):
    """n = 1 (a vertical prismatic joint with friction; a revolute joint on a tilted axis): the
    loops over joint pairs are empty and every array has one element, where gcc's
    maybe-uninitialized analysis differs. Every optimisation level, double and float."""
    spec = modelgen.load_spec(REPO_ROOT / "tests" / "fixtures" / f"{fixture}.toml")
    folder = modelgen.build(spec, tmp_path / "gen")
    for level in ("-O1", "-O2", "-O3", "-Os"):
        for flags in ([], [f"-D{fixture.upper()}_REAL_FLOAT"]):
            for src in sorted(folder.glob("*.c")):
                subprocess.run(["gcc", *STRICT, level, *flags, f"-I{REPO_ROOT / 'csrc'}",
                                f"-I{folder}", "-c", str(src), "-o", str(tmp_path / "x.o")],
                               check=True)


@pytest.mark.parametrize("source,old,new", [
    ("robots/planar2.toml", "q2", "qdm_1"),
    ("tests/fixtures/scara_rrpr.toml", '"q2"', '"qdm_1"'),
    ("tests/fixtures/scara_rrpr.toml", '"q2"', '"w_q1"'),
    ("tests/fixtures/scara_rrpr.toml", '"q2"', '"qd_q1"')])
def test_joint_names_like_the_derivations_own_symbols(source, old, new, tmp_path):
    """The derivation's own symbols (velocities, weights, the fused kernel's second velocity)
    are keyed by name in the printers: a joint named like one of them must not turn into it
    (`qdm_1` was the fused kernel's velocity, `qd_q1`/`w_q1` the CasADi velocity/weight of q1)."""
    import re
    name = "named"
    text = (REPO_ROOT / source).read_text()
    text = re.sub(r'^name = ".*"', f'name = "{name}"', text, count=1, flags=re.M)
    text = re.sub(rf"\b{re.escape(old)}\b" if old[0] != '"' else re.escape(old), new, text)
    spec_path = tmp_path / f"{name}.toml"
    spec_path.write_text(text)
    spec = modelgen.load_spec(spec_path)
    modelgen.build(spec, tmp_path / "gen")
    from pyadapt.model import RobotModel
    model = RobotModel(modelgen.derive(spec))
    kernels = ModelKernels(name, generated=tmp_path / "gen")
    rng = np.random.default_rng(3)
    for _ in range(20):
        args = _kernel_args(model, rng)
        q, qd, v, a, th, w, _ = args["products_dynamics"]
        args["products_dynamics"] = (q, qd, v, a, th, w, rng.normal(0, 2, model.n))
        for k in ("products_dynamics", "regressor_transpose_minv", "regressor_products"):
            ref = COMPOSED[k](model, *args[k])
            out = getattr(kernels, k)(*args[k])
            out = np.concatenate([np.ravel(o) for o in out]) if isinstance(out, tuple) else out
            assert np.abs(out - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max()), k


def _kernel_args(model, rng):
    q = rng.uniform(-np.pi, np.pi, model.n)
    qd, v, a = rng.normal(0, 2, (3, model.n))
    # grouped base parameters of serial robots keep M positive definite only near the truth
    spread = 0.05 if model.spec.kind in ("serial", "urdf") else 0.5
    for _ in range(1000):   # (light wrists, so101: even +-5 % can be indefinite at some q)
        th = model.theta_true * rng.uniform(1 - spread, 1 + 2 * spread, model.p)
        if np.linalg.eigvalsh(model.mass_matrix(q, th)).min() > 0:
            break
    x = np.concatenate([q, qd, th])
    tau, w = rng.normal(0, 3, (2, model.n))
    return {"mass_matrix": (q, th), "coriolis_matrix": (q, qd, th), "gravity": (q, th),
            "bias": (q, qd, th), "regressor": (q, qd, v, a), "regressor_offset": (q, qd, v, a),
            "regressor_products": (q, qd, v, a, th, w), "regressor_transpose": (q, qd, v, a, w),
            "products_dynamics": (q, qd, v, a, th, w, v), "regressor_transpose_minv": (q, qd, a, th, w),
            "model_torque": (q, qd, a, th),
            "inverse_dynamics": (q, qd, a), "ekf_f": (x, tau),
            "ekf_jacobian": (x, tau), "ekf_noise_input": (x,)}


@pytest.mark.parametrize("name", slow_when(BUNDLED, lambda r: r not in ("carleton", "scara4")))
@pytest.mark.parametrize("real,tol", [("double", 1e-12),
                                      pytest.param("float", 5e-5, marks=pytest.mark.slow)])
def test_c_matches_symbolic_model(name, real, tol):
    model = load_robot(name)
    kernels = ModelKernels(name, real)
    rng = np.random.default_rng(11)
    worst = {k: 0.0 for k in KERNELS}
    for _ in range(100):
        args = _kernel_args(model, rng)
        if real == "float":  # compare at the float-rounded inputs
            args = {k: tuple(np.float32(a).astype(float) for a in v) for k, v in args.items()}
        for k in KERNELS:
            ref = COMPOSED[k](model, *args[k]) if k in COMPOSED else getattr(model, k)(*args[k])
            out = getattr(kernels, k)(*args[k])
            if isinstance(out, tuple):
                out = np.concatenate([np.ravel(o) for o in out])
            assert out.shape == ref.shape
            err = np.abs(out - ref).max() / max(1.0, np.abs(ref).max())
            worst[k] = max(worst[k], err)
    assert max(worst.values()) <= tol, worst


@pytest.mark.parametrize("name", BUNDLED)
def test_combined_ekf_model_kernel_matches(name):
    model = load_robot(name)
    kernels = ModelKernels(name)
    rng = np.random.default_rng(12)
    for _ in range(50):
        args = _kernel_args(model, rng)["ekf_f"]
        qdd, Fa, Minv = kernels.ekf_model(*args)   # the blocks of f, F, Gw that depend on x
        f_ref, F_ref, Gw_ref = model.ekf_model(*args)
        n = model.n
        assert qdd.shape == (n,) and Fa.shape == (n, 2 * n + model.p) and Minv.shape == (n, n)
        for out, ref in ((qdd, f_ref[n:2 * n]), (Fa, F_ref[n:2 * n]),
                         (Minv, Gw_ref[n:2 * n, :n])):
            assert np.abs(out - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())
        # the rest of the reference is the constant structure the kernel leaves out
        assert np.array_equal(f_ref[:n], args[0][n:2 * n]) and not f_ref[2 * n:].any()
        assert np.array_equal(F_ref[:n], np.eye(n, 2 * n + model.p, n)) and not F_ref[2 * n:].any()


@pytest.mark.parametrize("name", ["planar2", "arm3", "ur5"])
def test_each_kernel_of_several_forms_keeps_the_cheapest_and_the_forms_agree(name):
    """model.json records, for the kernels with several forms, each form's operation count and
    the cheapest one as chosen (its count is the kernel's); the model torque's two forms
    compute the same numbers (the regressor forms': test_forms.py).
    (Serial robots also record the looped form's count of products_dynamics: test_looped.py.)"""
    import casadi as cs
    from modelgen.specs import load_spec
    from modelgen.rnea import derive_serial

    meta = json.loads((GENERATED / name / "model.json").read_text())
    assert set(meta["forms"]) == {"regressor_products", "regressor_transpose", "products_dynamics",
                                  "regressor_transpose_minv", "model_torque"}
    for kernel, rec in meta["forms"].items():
        straight = {k: v for k, v in rec["ops"].items() if k != "looped"}
        assert ("looped" in rec["ops"]) == (name != "planar2" and kernel == "products_dynamics")
        assert rec["ops"][rec["chosen"]] == min(straight.values()) == meta["ops"][kernel]
        expected = ({"dense"} if name == "planar2" else
                    {"rnea", "dense"} if kernel == "model_torque" else
                    {"graph", "power", "dense"})
        if kernel == "products_dynamics" and name != "planar2":
            expected |= {"graph, M a", "power, M a"}   # tau's M a from the M it returns
        assert set(straight) == expected
    if name == "planar2":
        return
    d = derive_serial(load_spec(ROBOTS_DIR / f"{name}.toml"))
    syms = [cs.vertcat(*s) for s in (d.q, d.qd, d.v, d.a, d.theta, d.w)]
    rng = np.random.default_rng(5)
    vals = [rng.normal(0, 1, d.n) for _ in range(4)] + [
        np.array([p.true for p in d.spec.parameters]), rng.normal(0, 1, d.n)]
    ev = lambda e: np.array(cs.Function("f", syms, [cs.densify(e)])(*vals)).ravel()  # noqa: E731
    # the regressor forms' numbers: test_forms.py
    mt = d.model_torque_forms()
    a, b = ev(mt["rnea"]), ev(mt["dense"])
    assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max())


def test_no_kernel_argument_shadows_the_printers_work_arrays():
    """The CasADi printer's temporaries live in a local array `w`; a kernel argument of that
    name would be shadowed inside the kernel (a wrong result, no compiler error)."""
    from modelgen.emit import ARRAY_SHAPES, KERNELS as TABLE
    args = {a for k in TABLE for a in k.inputs + k.outputs}
    assert args <= set(ARRAY_SHAPES)
    assert "w" not in args
    source = (GENERATED / "panda" / "panda_model.c").read_text()
    assert "panda_real w[" in source and "panda_real u[" not in source   # the name is still w


def test_kernels_return_nan_when_mass_matrix_not_positive_definite():
    kernels = ModelKernels("planar2")
    x = np.array([0.1, 0.2, 0.0, 0.0, -1.0, -2.0])  # negative inertias
    assert np.isnan(kernels.ekf_f(x, [0.0, 0.0])).all()
    assert np.isnan(kernels.ekf_jacobian(x, [0.0, 0.0])).all()
    assert np.isnan(kernels.ekf_noise_input(x)).all()
    assert all(np.isnan(out).all() for out in kernels.ekf_model(x, [0.0, 0.0]))
    assert np.isnan(kernels.regressor_transpose_minv(x[:2], x[2:4], [1.0, 0.0], x[4:],
                                                     [1.0, 1.0])).all()


def test_golden_generated_files_are_current(tmp_path, update_golden):
    """Regenerate the bundled robots and compare byte for byte (`--update-golden` rewrites)."""
    out = GENERATED if update_golden else tmp_path
    for name in BUNDLED:
        modelgen.build(modelgen.load_spec(ROBOTS_DIR / f"{name}.toml"), out)
    if update_golden:
        return
    for name in BUNDLED:
        fresh = sorted(p.name for p in (tmp_path / name).iterdir())
        committed = sorted(p.name for p in (GENERATED / name).iterdir())
        assert fresh == committed
        for fname in fresh:
            assert (tmp_path / name / fname).read_bytes() == (GENERATED / name / fname).read_bytes(), \
                f"generated/{name}/{fname} is stale: run `modelgen build` (or pytest --update-golden)"


def test_build_is_deterministic_across_hash_seeds(tmp_path):
    outs = []
    for seed in ("0", "12345"):
        out = tmp_path / seed
        env = dict(os.environ, PYTHONHASHSEED=seed)
        subprocess.run([sys.executable, "-m", "modelgen.cli", "build", "--out", str(out),
                        str(ROBOTS_DIR / "carleton.toml")], check=True, env=env,
                       capture_output=True)
        outs.append({p.name: p.read_bytes() for p in (out / "carleton").iterdir()})
    assert outs[0] == outs[1]


@pytest.mark.parametrize("name", BUNDLED)
def test_stamp_and_model_json(name):
    spec = modelgen.load_spec(ROBOTS_DIR / f"{name}.toml")
    meta = json.loads((GENERATED / name / "model.json").read_text())
    assert meta["name"] == name and meta["n"] == spec.n and meta["p"] == spec.p
    assert meta["joints"] == list(spec.joints)
    assert [p["name"] for p in meta["parameters"]] == [p.name for p in spec.parameters]
    assert [p["true"] for p in meta["parameters"]] == [p.true for p in spec.parameters]
    assert [p["initial"] for p in meta["parameters"]] == [p.initial for p in spec.parameters]
    assert [p["bounds"] for p in meta["parameters"]] == [list(p.bounds) for p in spec.parameters]
    assert set(meta["ops"]) == set(KERNELS) | {"ekf_model"}
    assert all(isinstance(v, int) and v >= 0 for v in meta["ops"].values())
    # gravity (horizontal planar2) and regressor_offset (no listed parameters) may be empty
    assert all(v > 0 for k, v in meta["ops"].items() if k not in ("gravity", "regressor_offset"))
    total = sum(meta["ops"].values())
    for f in (GENERATED / name).glob("*.[ch]"):
        head = f.read_text().split("*/")[0]
        assert "do not edit" in head
        assert f"modelgen {modelgen.__version__}" in head
        assert spec.sha256 in head
        assert f"operations: {total}" in head


def test_op_counts_follow_the_emitted_code():
    """Planar2's mass matrix: t0 = 2*th2 (1), cos (1), M0 = t0 + th1 + t0*t1 (3), M1 = th2 + t1*th2 (2)."""
    meta = json.loads((GENERATED / "planar2" / "model.json").read_text())
    assert meta["ops"]["mass_matrix"] == 7
    assert meta["ops"]["gravity"] == 0


def test_float_build_uses_float_math_only(tmp_path):
    """In the float build no double-precision math function is referenced."""
    obj = tmp_path / "m.o"
    subprocess.run(["gcc", *STRICT, "-O0", "-DPLANAR2_REAL_FLOAT", f"-I{REPO_ROOT / 'csrc'}", "-c",
                    str(GENERATED / "planar2" / "planar2_model.c"), "-o", str(obj)], check=True)
    syms = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True).stdout.split()
    assert "cosf" in syms and "sinf" in syms
    assert not {"cos", "sin", "sqrt"} & set(syms)


def test_one_kernel_table_gives_prototypes_model_json_and_cffi():
    """modelgen.emit.KERNELS produces the header's prototypes, model.json's "kernels" (with
    shapes in numbers) and, through the header, the cffi declarations."""
    import json
    import re

    from modelgen.emit import KERNELS
    from pyadapt.native.bindings import GENERATED, load_model_lib

    for robot in ("planar2", "ur5"):
        meta = json.loads((GENERATED / robot / "model.json").read_text())
        n, p = meta["n"], meta["p"]
        header = (GENERATED / robot / f"{robot}_model.h").read_text()
        protos = re.findall(rf"void {robot}_(\w+)\(([^)]*)\);", header)
        assert [k for k, _ in protos] == [k.name for k in KERNELS] == \
            [k["name"] for k in meta["kernels"]]
        for (name, args), entry in zip(protos, meta["kernels"]):
            names = [re.search(r"(\w+)\[\]", a).group(1) for a in args.split(",")]
            assert names == [a["name"] for a in entry["inputs"] + entry["outputs"]], name
        shapes = {k["name"]: {a["name"]: a["shape"] for a in k["inputs"] + k["outputs"]}
                  for k in meta["kernels"]}
        assert shapes["regressor"]["Y"] == [n, p]
        assert shapes["ekf_model"]["Fa"] == [n, 2 * n + p]
        assert shapes["ekf_noise_input"]["Gw"] == [2 * n + p, n + p]
        _, lib = load_model_lib(robot)
        assert all(hasattr(lib, f"{robot}_{k.name}") for k in KERNELS)
