"""The looped per-link form (modelgen/looped.py, csrc/pa_chain.h): the same numbers as the
Python model on robots of every kind of joint, axis and parameter set; strict C in double and
float; the measured rule in model.json; Python == C in the closed loop."""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import modelgen
from modelgen import looped
from modelgen.emit import render
from pyadapt.model import RobotModel
from pyadapt.native.bindings import ModelKernels
from pyadapt.paths import REPO_ROOT, ROBOTS_DIR

from test_emit import COMPOSED, GENERATED, STRICT, _kernel_args

FIXTURES = REPO_ROOT / "tests" / "fixtures"


def _spec(tmp_path, source: Path, name: str, mode: str | None = None):
    """A copy of a spec under another name, optionally with another parameter mode."""
    text = source.read_text()
    old_name = text.split('name = "', 1)[1].split('"', 1)[0]
    text = text.replace(f'name = "{old_name}"', f'name = "{name}"', 1)
    if mode is not None:
        text = text.replace('parameters = "base"', f"parameters = {mode}")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    if (source.parent / "urdf").is_dir():   # a URDF spec names its file relative to itself
        shutil.copytree(source.parent / "urdf", tmp_path / "urdf", dirs_exist_ok=True)
    return modelgen.load_spec(path)


def _looped_build(spec, out: Path, looped_on=True) -> Path:
    modelgen.build(spec, out, files=render(spec, looped_forms={"products_dynamics": looped_on}))
    return out


CASES = [  # (source spec, parameter mode): prismatic joints, friction, rotor inertia, odd axes
    (FIXTURES / "scara_rrpr.toml", None),                 # R-R-P-R, smooth Coulomb, base set
    (FIXTURES / "scara_rrpr.toml", '"standard"'),
    (FIXTURES / "scara_rrpr.toml", '"physical"'),
    (FIXTURES / "scara_rrpr.toml", '["q1_m", "q2_mx", "d3_m", "q4_izz", "q1_fv", "d3_fc", "q2_ia"]'),
    (FIXTURES / "lift1.toml", None),                      # one vertical prismatic joint
    (FIXTURES / "pend1.toml", None),                      # one revolute joint, tilted (DH twist)
    (FIXTURES / "prism_dh.toml", None),                   # P-R-P-R-P: prismatic first and last
    (FIXTURES / "prism_dh.toml", '["d1_m", "q2_mx", "d3_m", "q4_izz", "d1_fv", "d3_fc", "q2_ia"]'),
    (FIXTURES / "axes7.toml", None),                      # URDF: revolute and prismatic axes off
    (FIXTURES / "axes7.toml", '"standard"'),              # the grid (turned frames), a fixed
    (FIXTURES / "axes7.toml", '"physical"'),              # joint, tilted gravity
    (ROBOTS_DIR / "arm3.toml", None),
    (ROBOTS_DIR / "so101.toml", None),                    # URDF: frames not on a grid
]


@pytest.mark.parametrize("source,mode", CASES,
                         ids=[f"{s.stem}-{(m or 'spec').strip(chr(34))[:8]}" for s, m in CASES])
def test_looped_products_dynamics_matches_the_python_model(tmp_path, source, mode):
    spec = _spec(tmp_path, source, "lp", mode)
    kernels = ModelKernels("lp", generated=_looped_build(spec, tmp_path / "gen"))
    assert "pa_chain_pass" in (tmp_path / "gen" / "lp" / "lp_model.c").read_text()
    model = RobotModel(modelgen.derive(spec))
    rng = np.random.default_rng(7)
    for _ in range(30):
        q, qd, v, a, th, w, _ = _kernel_args(model, rng)["products_dynamics"]
        qm = rng.normal(0, 2, model.n)
        ref = COMPOSED["products_dynamics"](model, q, qd, v, a, th, w, qm)
        out = np.concatenate([np.ravel(o) for o in kernels.products_dynamics(q, qd, v, a, th,
                                                                             w, qm)])
        assert np.abs(out - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())


@pytest.mark.parametrize("fixture", ["scara_rrpr", "lift1"])
def test_looped_form_builds_strictly_at_every_level(tmp_path, fixture):
    spec = _spec(tmp_path, FIXTURES / f"{fixture}.toml", fixture)
    folder = _looped_build(spec, tmp_path / "gen") / fixture
    for level in ("-O1", "-O2", "-O3", "-Os"):
        for flags in ([], [f"-D{fixture.upper()}_REAL_FLOAT"]):
            subprocess.run(["gcc", *STRICT, level, *flags, f"-I{REPO_ROOT / 'csrc'}",
                            f"-I{folder}", "-c", str(folder / f"{fixture}_model.c"),
                            "-o", str(tmp_path / "m.o")], check=True)


def test_the_rule_picks_by_the_measured_threshold_and_model_json_records_both():
    """Serial robots record the looped form's count beside the straight-line ones; the
    kernel takes it above the measured threshold, and the emitted code follows the choice.
    Robots without a chain have no looped form. The bundled arms are below the threshold; the
    8-joint test arm (tests/fixtures/chain8.toml) is above it."""
    limit = looped.LOOPED_ABOVE_OPS["products_dynamics"]
    metas = {robot: (json.loads((GENERATED / robot / "model.json").read_text()),
                     (GENERATED / robot / f"{robot}_model.c").read_text())
             for robot in ("arm3", "scara4", "so101", "ur5", "panda", "planar2", "carleton")}
    files = render(modelgen.load_spec(FIXTURES / "chain8.toml"))
    metas["chain8"] = (json.loads(files["model.json"]), files["chain8_model.c"])
    for robot, (meta, source) in metas.items():
        rec = meta["forms"]["products_dynamics"]
        straight = {k: v for k, v in rec["ops"].items() if k != "looped"}
        if robot in ("planar2", "carleton"):
            assert "looped" not in rec["ops"] and "pa_chain" not in source
            continue
        assert rec["ops"]["looped"] > 0
        expect = "looped" if min(straight.values()) > limit else min(straight, key=straight.get)
        assert rec["chosen"] == expect, robot
        assert (expect == "looped") == (robot == "chain8"), robot
        assert meta["ops"]["products_dynamics"] == rec["ops"][expect]
        assert ("pa_chain_pass" in source) == (expect == "looped")


@pytest.mark.parametrize("integrator", ["rk4", "discrete"])
def test_python_equals_c_with_the_looped_form(tmp_path, monkeypatch, integrator):
    """Lee-Khalil's step on the R-R-P-R arm (friction, rotor inertia, a prismatic joint) with
    its fused kernel in the looped form: Python == C at every step."""
    import sys
    sys.path.insert(0, str(REPO_ROOT / "tests" / "controllers"))
    from test_fault_semantics import _assert_same, _pair
    import pyadapt.native.bindings as bindings

    spec = _spec(tmp_path, FIXTURES / "scara_rrpr.toml", "scara_lp")
    folder = _looped_build(spec, tmp_path / "gen")
    monkeypatch.setattr(bindings, "generated_for", lambda model: folder)
    model = RobotModel(modelgen.derive(spec))
    py, c = _pair(model, "lee-khalil", integrator=integrator)
    assert not py.diverged
    _assert_same(py, c)


def test_an_override_for_a_kernel_without_a_looped_form_is_an_error():
    spec = modelgen.load_spec(FIXTURES / "lift1.toml")
    with pytest.raises(ValueError, match="no looped form"):
        render(spec, looped_forms={"model_torque": True})
