"""modelgen CLI: help, build output, check output and exit codes."""
import subprocess
import sys

from pyadapt.model import ROBOTS_DIR


def run(*args):
    return subprocess.run([sys.executable, "-m", "modelgen.cli", *args], capture_output=True,
                          text=True)


def test_help():
    for args in ([], ["build"], ["check"]):
        proc = run(*args, "--help")
        assert proc.returncode == 0 and "usage" in proc.stdout


def test_build_prints_generation_time(tmp_path):
    proc = run("build", "--out", str(tmp_path), str(ROBOTS_DIR / "planar2.toml"))
    assert proc.returncode == 0, proc.stderr
    assert "planar2: n=2 p=2" in proc.stdout and "generated in" in proc.stdout
    assert sorted(p.name for p in (tmp_path / "planar2").iterdir()) == [
        "CMakeLists.txt", "Makefile", "model.json", "planar2_control.c", "planar2_control.h",
        "planar2_defaults.c", "planar2_defaults.h", "planar2_model.c", "planar2_model.h"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folders left


def test_check_reports_every_property():
    proc = run("check", str(ROBOTS_DIR / "carleton.toml"))
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "n = 2" in out and "p = 3" in out
    for name in ("theta1: true 0.35", "theta2: true 0.15", "theta3: true 0.07"):
        assert name in out
    for prop in ("M symmetric", "M positive definite at true theta", "Mdot - 2C skew-symmetric",
                 "Y theta = M a + C v + G", "M linear in theta"):
        assert f"[ok] {prop}" in out


def test_check_fails_when_mass_matrix_not_positive_definite(tmp_path):
    text = (ROBOTS_DIR / "carleton.toml").read_text().replace(
        "true = 0.07\ninitial = 0.05", "true = 0.9\ninitial = 0.05")
    spec = tmp_path / "c.toml"
    spec.write_text(text)
    proc = run("check", str(spec))
    assert proc.returncode == 2
    assert "[FAIL] M positive definite at true theta" in proc.stdout
    assert str(spec) in proc.stderr


def test_bad_argument_exit_2():
    proc = run("build", "--bogus")
    assert proc.returncode == 2
