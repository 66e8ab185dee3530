"""Non-physical true link inertias (kinds "serial" and "urdf") are a SpecError: negative mass,
inertia of a massless link, principal moments below zero or breaking the triangle inequality.
`modelgen build` exits 2 naming the file, the key and the link and writes nothing; `modelgen
check` names real spec keys in every message. Valid edge cases (massless links, point masses,
thin rods and plates: the inequalities tight) still build."""
import subprocess
import sys
from dataclasses import replace

import pytest

from modelgen import cli, load_spec

# --- a two-link DH table; link 2's inertial data are the placeholders ------------------------
DH_SPEC = '''name = "phys2"
joints = ["q1", "q2"]

[model]
kind = "serial"
gravity = [0.0, -9.81, 0.0]

[[model.links]]
a = 0.4
mass = 2.0
com = [-0.2, 0.0, 0.0]
inertia = [0.002, 0.03, 0.03, 0.0, 0.0, 0.0]

[[model.links]]
a = 0.3
mass = MASS
com = [-0.15, 0.0, 0.0]
inertia = INERTIA
'''


def dh_spec(tmp_path, mass=1.0, inertia=(0.001, 0.01, 0.01, 0.0, 0.0, 0.0)):
    spec = tmp_path / "phys2.toml"
    spec.write_text(DH_SPEC.replace("MASS", repr(mass)).replace("INERTIA", repr(list(inertia))))
    return spec


# --- a URDF: base -(j1, z)- l1 -(j2, y)- l2 -(fixed)- sensor, l2 -(fixed)- frame ------------------
def inertial(mass, ixx=0.01, iyy=0.01, izz=0.005, ixy=0.0, ixz=0.0, iyz=0.0):
    return (f'<inertial><origin xyz="0 0 0.1" rpy="0.3 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" '
            f'izz="{izz}"/></inertial>')


def joint(name, parent, child, kind="revolute", axis="0 1 0"):
    limit = '<limit lower="-3" upper="3" effort="10" velocity="2"/>' if kind != "fixed" else ""
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="{axis}"/>{limit}</joint>')


def urdf_spec(tmp_path, l2=inertial(1.0), sensor=inertial(0.2)):
    """`l2` and `sensor` (rigidly on l2): the <inertial> of those links; `frame` (also on l2)
    never has one (massless)."""
    links = [f'<link name="base">{inertial(3.0)}</link>', f'<link name="l1">{inertial(1.5)}</link>',
             f'<link name="l2">{l2}</link>', f'<link name="sensor">{sensor}</link>',
             '<link name="frame"/>']
    joints = [joint("j1", "base", "l1", axis="0 0 1"), joint("j2", "l1", "l2"),
              joint("sensor_joint", "l2", "sensor", "fixed"),
              joint("frame_joint", "l2", "frame", "fixed")]
    (tmp_path / "toy.urdf").write_text('<?xml version="1.0"?>\n<robot name="toy">\n'
                                       + "\n".join(links + joints) + "\n</robot>\n")
    spec = tmp_path / "toy.toml"
    spec.write_text('name = "toy"\n\n[model]\nkind = "urdf"\nfile = "toy.urdf"\nroot = "base"\n'
                    'tip = "frame"\nparameters = "standard"\n')
    return spec


def run(*args):
    return subprocess.run([sys.executable, "-m", "modelgen.cli", *args], capture_output=True,
                          text=True)


def build_fails(spec, out, key, fragments):
    proc = run("build", str(spec), "--out", str(out))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {spec}: {key}: "), proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert not out.exists()
    return lines[0]


ROD = 0.01 / 12   # a thin rod of 1 kg and 0.1 m along x: principal moments 0, ROD, ROD
DH_BAD = {
    "negative_mass": (dict(mass=-1.0), "model.links[1].mass", ["must not be negative", "-1.0"]),
    "negative_iyy": (dict(inertia=(0.001, -0.01, 0.01, 0, 0, 0)), "model.links[1].inertia",
                     ["joint 'q2'", "not positive semidefinite", "principal moments -0.01"]),
    "negative_izz": (dict(inertia=(0.001, 0.01, -0.01, 0, 0, 0)), "model.links[1].inertia",
                     ["joint 'q2'", "not positive semidefinite", "-0.01"]),
    "triangle_broken": (dict(inertia=(1.0, 1.0, 3.0, 0, 0, 0)), "model.links[1].inertia",
                        ["joint 'q2'", "triangle inequality", "principal moments 1, 1, 3",
                         "3 > 1 + 1 by 1"]),
    "triangle_barely_broken": (dict(inertia=(0.001, 0.002, 0.003 * (1 + 1e-6), 0, 0, 0)),
                               "model.links[1].inertia", ["triangle inequality", "by 3e-09"]),
    "large_ixy": (dict(inertia=(0.01, 0.01, 0.01, 0.05, 0, 0)), "model.links[1].inertia",
                  ["not positive semidefinite", "principal moments -0.04, 0.01, 0.06"]),
    "massless_with_inertia": (dict(mass=0.0), "model.links[1].inertia",
                              ["joint 'q2'", "not zero but the mass is 0"]),
}


@pytest.mark.parametrize("case", sorted(DH_BAD))
def test_dh_non_physical_is_rejected(tmp_path, case):
    link2, key, fragments = DH_BAD[case]
    build_fails(dh_spec(tmp_path, **link2), tmp_path / "out", key, fragments)


URDF_BAD = {
    "negative_mass": (dict(l2=inertial(-1.0)), ["link 'l2'", "negative mass -1.0"]),
    "negative_iyy": (dict(l2=inertial(1.0, iyy=-0.01)),
                     ["link 'l2'", "not positive semidefinite", "-0.01"]),
    "triangle_broken": (dict(l2=inertial(1.0, ixx=1, iyy=1, izz=3)),
                        ["link 'l2'", "triangle inequality", "3 > 1 + 1 by 1"]),
    "large_ixy": (dict(sensor=inertial(0.2, ixy=0.05)),   # on a link merged by a fixed joint
                  ["link 'sensor'", "not positive semidefinite"]),
    "massless_with_inertia": (dict(sensor=inertial(0.0)), ["link 'sensor'", "mass is 0"]),
}


@pytest.mark.parametrize("case", sorted(URDF_BAD))
def test_urdf_non_physical_is_rejected(tmp_path, case):
    links, fragments = URDF_BAD[case]
    build_fails(urdf_spec(tmp_path, **links), tmp_path / "out", "model.file",
                ["toy.urdf: ", "inertia" if case != "negative_mass" else "mass", *fragments])


DH_GOOD = {
    "point_mass": dict(inertia=(0, 0, 0, 0, 0, 0)),
    "thin_rod": dict(inertia=(0, ROD, ROD, 0, 0, 0)),
    "thin_rod_diagonal": dict(inertia=(ROD / 2, ROD / 2, ROD, -ROD / 2, 0, 0)),  # along (1,1,0)
    "thin_plate": dict(inertia=(0.001, 0.002, 0.003, 0, 0, 0)),
}


@pytest.mark.parametrize("case", sorted(DH_GOOD))
def test_dh_edge_cases_load(tmp_path, case):
    assert load_spec(dh_spec(tmp_path, **DH_GOOD[case])).n == 2


def test_edge_cases_build(tmp_path):
    """A massless URDF link (no <inertial>: a note), a link of mass 0 and zero inertia, a point
    mass and a thin rod (diagonal, so off-diagonal terms) all build."""
    rod = inertial(0.5, ixx=ROD / 2, iyy=ROD / 2, izz=ROD, ixy=-ROD / 2)
    urdf = urdf_spec(tmp_path, l2=rod, sensor=inertial(0.0, ixx=0, iyy=0, izz=0))
    dh = dh_spec(tmp_path, inertia=(0, 0, 0, 0, 0, 0))
    proc = run("build", str(urdf), str(dh), "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    assert "link 'frame' has no <inertial>: taken as massless" in proc.stdout
    assert (tmp_path / "out" / "toy" / "model.json").is_file()
    assert (tmp_path / "out" / "phys2" / "model.json").is_file()


def test_check_reports_the_spec_error(tmp_path):
    spec = dh_spec(tmp_path, inertia=(0.001, 0.01, -0.01, 0, 0, 0))
    built, checked = run("build", str(spec), "--out", str(tmp_path / "out")), run("check", str(spec))
    assert checked.returncode == 2 and checked.stdout == ""
    assert checked.stderr == built.stderr
    assert "model.links[1].inertia" in checked.stderr


def test_check_valid_serial_spec_passes(tmp_path):
    proc = run("check", str(dh_spec(tmp_path)))
    assert proc.returncode == 0, proc.stderr
    assert "[FAIL]" not in proc.stdout and proc.stdout.count("[ok]") == 6


def failed_keys(capsys, spec):
    assert cli.main(["check", str(spec), "--samples", "5"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    prefix = f"{spec}: "
    assert lines and all(line.startswith(prefix) for line in lines), lines
    return [line[len(prefix):].split(": property failed: ")[0] for line in lines]


@pytest.mark.parametrize("kind", ["serial", "urdf"])
def test_check_failures_name_real_keys(tmp_path, monkeypatch, capsys, kind):
    """Every property made to fail names a key of that spec kind, never model.mass_matrix."""
    import modelgen.check

    real = modelgen.check.run_checks
    monkeypatch.setattr(modelgen.check, "run_checks",
                        lambda *a, **k: [replace(r, ok=False) for r in real(*a, **k)])
    spec = dh_spec(tmp_path) if kind == "serial" else urdf_spec(tmp_path)
    allowed = {"serial": {"model.links", "model.parameters"},
               "urdf": {"model.file", "model.parameters"}}[kind]
    keys = failed_keys(capsys, spec)
    assert len(keys) == 6 and set(keys) <= allowed, keys


@pytest.mark.parametrize("kind", ["serial", "urdf"])
def test_check_positive_definite_names_the_link(tmp_path, monkeypatch, capsys, kind):
    """A singular M (a massless tip, let past build's own regularity check) blames its joint."""
    import modelgen.regular

    monkeypatch.setattr(modelgen.regular, "check_regular", lambda *a, **k: None)
    if kind == "serial":
        spec, key = dh_spec(tmp_path, mass=0.0, inertia=(0, 0, 0, 0, 0, 0)), "model.links[1]"
    else:
        empty = inertial(0.0, ixx=0, iyy=0, izz=0)
        spec, key = urdf_spec(tmp_path, l2=empty, sensor=empty), "model.file"
    assert cli.main(["check", str(spec), "--samples", "5"]) == 2
    captured = capsys.readouterr()
    assert "[FAIL] M positive definite at true theta" in captured.out
    assert f"{spec}: {key}: property failed: M positive definite" in captured.err
    assert "mostly joint" in captured.err
