"""Malformed specs: exit code 2, one message naming the file and the key, nothing written."""
import subprocess
import sys

import pytest
from conftest import run_cli

from modelgen.cli import main
from pyadapt.paths import ROBOTS_DIR

GOOD = (ROBOTS_DIR / "planar2.toml").read_text()


def replace(old, new, count=1):
    assert old in GOOD, old
    return GOOD.replace(old, new, count)


# case id -> (spec text or None for a missing file, fragment the message must contain)
CORPUS = {
    "missing_name": (replace('name = "planar2"\n', ""), "name"),
    "missing_model": (replace('[model]\nkind = "mass-matrix"', "[modelx]\nkind = 1"), "modelx"),
    "missing_mass_matrix": (replace("mass_matrix = [", "mass_matrixx = ["), "model.mass_matrixx"),
    "missing_bounds": (replace("bounds = [0.1, 10.0]\n", "", 1), "parameters.theta1.bounds"),
    "joints_wrong_type": (replace('joints = ["q1", "q2"]', 'joints = "q1"'), "joints"),
    "true_wrong_type": (replace("true = 1.0", 'true = "one"'), "parameters.theta1.true"),
    "true_is_bool": (replace("true = 1.0", "true = true"), "parameters.theta1.true"),
    "non_symmetric": (replace('["theta2 + theta2*cos(q2)",              "theta2"]',
                              '["theta2 + theta1*cos(q2)", "theta2"]'), "model.mass_matrix[0][1]"),
    "nonlinear_in_theta": (replace('"theta2"],\n]', '"theta2**2"],\n]'), "model.mass_matrix[1][1]"),
    "theta_free_term": (replace('"theta2"],\n]', '"1 + theta2"],\n]'), "model.mass_matrix[1][1]"),
    "nonlinear_potential": (replace('potential = "0"', 'potential = "theta1*theta2*cos(q1)"'),
                            "model.potential"),
    "unknown_symbol": (replace('"theta2"],\n]', '"theta2 + m3"],\n]'), "'m3'"),
    "unknown_function": (replace('"theta2"],\n]', '"theta2*foo(q2)"],\n]'), "'foo'"),
    "joint_count_mismatch": (replace('joints = ["q1", "q2"]', 'joints = ["q1", "q2", "q3"]'),
                             "model.mass_matrix"),
    "invalid_robot_name": (replace('name = "planar2"', 'name = "Planar-2"'), "name"),
    "inverted_bounds": (replace("bounds = [0.1, 10.0]", "bounds = [10.0, 0.1]"),
                        "parameters.theta1.bounds"),
    "initial_outside_bounds": (replace("initial = 1.5", "initial = 20.0"),
                               "parameters.theta1.initial"),
    "nan_value": (replace("true = 1.0", "true = nan"), "parameters.theta1.true"),
    "infinite_bound": (replace("bounds = [0.1, 10.0]", "bounds = [0.1, inf]"),
                       "parameters.theta1.bounds[1]"),
    "duplicate_parameter": (GOOD + "\n[parameters.theta1]\ntrue = 1.0\ninitial = 1.0\n"
                            "bounds = [0.1, 2.0]\n", "theta1"),
    "bad_expression_syntax": (replace('"theta2"],\n]', '"theta2 + * cos(q2)"],\n]'),
                              "model.mass_matrix[1][1]"),
    "empty_file": ("", "empty spec"),
    "not_toml": ("this is { not toml\n", "not valid TOML"),
    "missing_file": (None, "file not found"),
    "unknown_kind": (replace('kind = "mass-matrix"', 'kind = "lagrangian"'), "model.kind"),
    "unknown_key_typo": (replace("initial = 1.5", "intial = 1.5"), "parameters.theta1.intial"),
    "unknown_top_level_key": ("paramters = 1\n" + GOOD, "paramters"),
    "torque_limit_length": (GOOD + "\n[limits]\ntorque = [1.0]\n", "limits.torque"),
    "negative_torque_limit": (GOOD + "\n[limits]\ntorque = [1.0, -2.0]\n", "limits.torque"),
    "duplicate_joint": (replace('joints = ["q1", "q2"]', 'joints = ["q1", "q1"]'), "joints"),
    "name_clash": (replace('joints = ["q1", "q2"]', 'joints = ["q1", "theta1"]'), "theta1"),
    "reserved_derived_name": (replace('joints = ["q1", "q2"]', 'joints = ["q2_dot", "q2"]'),
                              "joints[0]"),
    "huge_exponent": (replace('"theta2"],\n]', '"theta2*9**9**9"],\n]'), "model.mass_matrix[1][1]"),
    "number_overflows_double": (replace('"theta2"],\n]', '"theta2*1e400"],\n]'),
                                "model.mass_matrix[1][1]"),
    "not_real": (replace('"theta2"],\n]', '"theta2*sqrt(-2)"],\n]'), "model.mass_matrix[1][1]"),
    "runtime_prefix_name": (replace('name = "planar2"', 'name = "pa"'), "name"),
    "kind_not_a_string": (replace('kind = "mass-matrix"', 'kind = ["mass-matrix"]'), "model.kind"),
    "expression_not_scalar": (replace('"theta2"],\n]', '"(theta2, q1)"],\n]'),
                              "model.mass_matrix[1][1]"),
}


@pytest.mark.parametrize("case", sorted(CORPUS))
def test_bad_spec_exit_2_message_and_nothing_written(case, tmp_path, capsys):
    # in-process (modelgen.cli.main); the subprocess tests below go through `python -m`
    text, fragment = CORPUS[case]
    spec = tmp_path / f"{case}.toml"
    if text is not None:
        spec.write_text(text)
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(capsys, main, "build", "--out", out, spec)
    assert code == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert str(spec) in lines[0]
    assert fragment in lines[0], lines[0]
    assert stdout == ""
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("case", ["nonlinear_in_theta", "missing_file", "not_toml"])
def test_bad_spec_through_the_command_line(case, tmp_path):
    text, fragment = CORPUS[case]
    spec = tmp_path / f"{case}.toml"
    if text is not None:
        spec.write_text(text)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "modelgen.cli", "build", "--out", str(out),
                           str(spec)], capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and fragment in proc.stderr and str(spec) in proc.stderr
    assert proc.stdout == "" and (not out.exists() or not any(out.iterdir()))


def test_one_bad_spec_among_good_ones_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(CORPUS["nonlinear_in_theta"][0])
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "modelgen.cli", "build", "--out", str(out),
                           str(ROBOTS_DIR / "carleton.toml"), str(bad)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert not out.exists() or not any(out.iterdir())


def test_corpus_is_large_enough():
    assert len(CORPUS) >= 15
