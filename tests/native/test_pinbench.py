"""`pyadapt bench --against pinocchio`: the two native programs compute the same robot (equal
checksums over the same states), and callgrind counts per call are positive and stable."""
import shutil

import pytest

pytest.importorskip("pinocchio")
from pyadapt.native import pinbench  # noqa: E402


@pytest.mark.slow
def test_generated_kernels_and_pinocchio_agree_on_the_exported_model():
    kernels = ("inverse_dynamics", "mass_matrix")
    result = pinbench.against_pinocchio(robots=("ur5",), kernels=kernels, repeats=1,
                                        calls=640, count_calls=64, progress=False)
    rows = {r["kernel"]: r for r in result["rows"]}
    assert set(rows) == set(kernels)
    for r in rows.values():   # tau[0] (rnea) and M[0][0] (crba) summed over the same 640 states
        ours, theirs = r["generated"]["checksum"], r["counterpart"]["checksum"]
        assert ours == pytest.approx(theirs, rel=1e-9), r["kernel"]
        assert r["generated"]["ns_median"] > 0 and r["counterpart"]["ns_median"] > 0
    if shutil.which("valgrind"):
        for r in rows.values():
            assert r["generated"]["instructions"] > 100 and r["counterpart"]["instructions"] > 100
            assert r["instruction_ratio"] == pytest.approx(
                r["counterpart"]["instructions"] / r["generated"]["instructions"])
    assert "| ur5 | inverse_dynamics | rnea |" in pinbench.format_against(result)


def test_kernel_signatures_come_from_the_kernel_table():
    assert pinbench.kernel_signature("ur5", "inverse_dynamics") == [
        (True, "q"), (True, "qd"), (True, "qdd"), (False, "tau")]
    assert pinbench.kernel_signature("panda", "ekf_model") == [
        (True, "x"), (True, "tau"), (False, "qdd"), (False, "Fa"), (False, "Minv")]
    with pytest.raises(RuntimeError, match="lists no kernel"):
        pinbench.kernel_signature("ur5", "no_such_kernel")


def test_a_spec_that_is_not_urdf_is_refused():
    with pytest.raises(pinbench.BenchUnavailable, match="urdf"):
        pinbench.pinocchio_model("arm3")


def _row(robot, kernel, ours, theirs):
    side = {"ns_median": 1.0, "ns_min": 1.0, "ns_max": 1.0}
    return {"robot": robot, "kernel": kernel, "pinocchio": "x", "time_ratio": 1.0,
            "instruction_ratio": theirs / ours, "generated": {**side, "instructions": ours},
            "counterpart": {**side, "instructions": theirs}}


def test_the_table_states_whether_every_kernel_is_two_times_ahead():
    result = {"pinocchio_version": "4", "cflags": ["-O3"], "callgrind": True, "calls": 1,
              "repeats": 1, "rows": [_row("ur5", "crba_like", 100, 300),
                                     _row("panda", "coriolis_matrix", 100, 205)]}
    text = pinbench.format_against(result)
    assert "every kernel (lowest: panda coriolis_matrix, 2.05x)" in text
    result["rows"].append(_row("panda", "ekf_model", 100, 199))
    assert "NOT every kernel (lowest: panda ekf_model, 1.99x)" in pinbench.format_against(result)
    result["callgrind"] = False
    assert "Target" not in pinbench.format_against(result)
