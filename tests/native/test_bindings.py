"""C core vs the Python reference: closed-loop equivalence, float build, safety, sanitizers."""
import shutil
import subprocess

import numpy as np
import pytest
from conftest import slow_when

from pyadapt.studies.bench import paper_setup
from pyadapt.controllers.base import Measurement, Reference
from pyadapt.sim.measurement import PositionSensor
from pyadapt.native.bindings import CSRC, GENERATED, NativeController, load_model_lib
from pyadapt.sim.simulate import SimConfig, simulate

CASES = [(r, c) for r in ("planar2", "carleton") for c in ("lee-khalil", "craig", "ekf")]


def _run(robot, controller, noise, backend, duration, real="double", seed=7):
    model, ctrl, traj, Ts = paper_setup(robot, controller)
    sensor = PositionSensor(noise, seed=seed)
    return simulate(model, ctrl, traj, sensor, SimConfig(Ts=Ts, duration=duration),
                    backend=backend, real=real), ctrl


def _state_log_python(res, ctrl):
    """The reference's per-step state z, rebuilt from its estimates log."""
    est = res.estimates
    if ctrl.name == "lee-khalil":
        return np.hstack([est["e_hat"], est["edot_hat"], est["theta_hat"]])
    return np.hstack([est["q_hat"], est["qd_hat"], est["theta_hat"]])


# carleton Craig noise-free by default (tests/controllers/test_fault_semantics.py runs every controller
# Python == C on a SCARA by default); planar2 (20 000 samples in Python), noise: slow
@pytest.mark.parametrize("robot,controller", slow_when(CASES, lambda c: c != ("carleton", "craig")))
@pytest.mark.parametrize("noise", slow_when(["none", "uniform"], lambda n: n == "uniform"))
def test_closed_loop_matches_python_reference_every_step(robot, controller, noise):
    py, ctrl = _run(robot, controller, noise, "python", 20.0)
    c, _ = _run(robot, controller, noise, "c", 20.0)
    assert not py.diverged and not c.diverged
    assert len(py.t) == len(c.t) == int(round(20.0 / (py.t[1] - py.t[0])))
    tol = lambda ref: 1e-9 * np.maximum(1.0, np.abs(ref))  # noqa: E731
    assert np.all(np.abs(c.torque - py.torque) <= tol(py.torque))
    assert np.all(np.abs(c.q - py.q) <= tol(py.q))
    assert np.all(np.abs(c.theta_hat - py.theta_hat) <= tol(py.theta_hat))
    nx = 2 * ctrl.n + ctrl.p
    if controller == "ekf":
        # full covariance every step: C logs z = [x, P]; the reference logs diag(P) and x
        Pc = c.estimates["z"][:, nx:]
        diag = Pc[:, :: nx + 1]
        assert np.all(np.abs(diag - py.estimates["P_diag"]) <= tol(py.estimates["P_diag"]))
        P_last = Pc[-1].reshape(nx, nx)
        np.testing.assert_array_equal(P_last, P_last.T)
        assert np.linalg.eigvalsh(P_last).min() > 0
        for key in ("q_hat", "qd_hat"):
            assert np.all(np.abs(c.estimates[key] - py.estimates[key]) <= tol(py.estimates[key]))
    else:
        zp = _state_log_python(py, ctrl)
        zc = c.estimates["z"]
        assert np.all(np.abs(zc - zp) <= tol(zp))


def test_ekf_full_covariance_matches_reference_step_by_step():
    """Step both implementations side by side and compare the whole P every step."""
    from pyadapt.controllers.ekf import EKF

    model, ctrl, traj, Ts = paper_setup("planar2", "ekf")
    native = NativeController(model, ctrl, Ts)
    ref_ctrl = EKF(model, ctrl.cfg)
    rq, rqd, rqdd = traj.evaluate(np.arange(3000) * Ts)
    y = np.zeros(2)
    native.reset(y)
    ref_ctrl.reset(y)
    rng = np.random.default_rng(1)
    for k in range(3000):
        r = Reference(rq[k], rqd[k], rqdd[k])
        meas = Measurement(rq[k] + rng.uniform(-1e-3, 1e-3, 2))
        tc = native.step(meas, r, Ts)
        tp = ref_ctrl.step(meas, r, Ts)
        assert np.all(np.abs(tc - tp) <= 1e-9 * np.maximum(1, np.abs(tp)))
        assert np.all(np.abs(native.z - ref_ctrl.z) <= 1e-9 * np.maximum(1, np.abs(ref_ctrl.z)))
    assert native.c.cov_events == 0


@pytest.mark.parametrize("robot,controller", [(r, c) for r, c in CASES if c != "lee-khalil"])
def test_float_build_close_to_double(robot, controller):
    d, _ = _run(robot, controller, "none", "c", 2.0)
    f, _ = _run(robot, controller, "none", "c", 2.0, real="float")
    peak_T = np.abs(d.torque).max(axis=0)
    assert np.all(np.abs(f.torque - d.torque).max(axis=0) <= 1e-3 * peak_T)
    dl, _ = _run(robot, controller, "none", "c", 20.0)
    fl, _ = _run(robot, controller, "none", "c", 20.0, real="float")
    pd, pf = np.abs(dl.error).max(axis=0), np.abs(fl.error).max(axis=0)
    assert np.all(np.abs(pf - pd) <= 0.02 * pd)


def test_non_finite_inputs_give_their_status_finite_torque_and_recover():
    from pyadapt import status as st
    for controller in ("lee-khalil", "craig", "ekf"):
        model, ctrl, traj, Ts = paper_setup("planar2", controller)
        native = NativeController(model, ctrl, Ts)
        native.reset(np.zeros(2))
        good = Reference(np.zeros(2), np.zeros(2), np.zeros(2))
        z0 = native.z.copy()
        # a non-finite reference: gravity hold (zero in the horizontal plane), state kept
        tau = native.step(Measurement(np.zeros(2)), Reference(np.zeros(2), np.array([np.inf, 0]),
                                                              np.zeros(2)), Ts)
        assert native.last_status == st.PA_ERR_INPUT
        np.testing.assert_array_equal(tau, 0.0)
        np.testing.assert_array_equal(native.z, z0)
        # a non-finite measurement: rejected, replaced by the prediction, counted
        tau = native.step(Measurement(np.array([np.nan, 0.0])), good, Ts)
        assert native.last_status == st.PA_WARN_OUTLIER and np.all(np.isfinite(tau))
        assert native.counters["outliers"] == 1 and np.all(np.isfinite(native.z))
        # a non-finite state: finite torque, PA_ERR_STATE, re-initialised from the measurement
        # (joint 1's estimate: joint 0's would be repaired by the re-sync after its rejection)
        native.c.z[1] = float("nan")
        tau = native.step(Measurement(np.zeros(2)), good, Ts)
        assert native.last_status == st.PA_ERR_STATE and np.all(np.isfinite(tau))
        assert np.all(np.isfinite(native.z)) and native.counters["recoveries"] == 1
        native.step(Measurement(np.zeros(2)), good, Ts)
        assert native.last_status == st.PA_OK                   # recovered, not latched
        assert native.c.errors == 2


def test_invalid_config_is_rejected():
    from pyadapt.controllers.lee_khalil import LeeKhalil, LeeKhalilConfig
    model, _, _, Ts = paper_setup("planar2", "lee-khalil")
    with pytest.raises(ValueError, match="status 1"):
        NativeController(model, LeeKhalil(model, LeeKhalilConfig(epsilon=-1.0)), Ts)


def test_loss_of_positive_definiteness_is_counted():
    model, ctrl, traj, Ts = paper_setup("planar2", "ekf")
    native = NativeController(model, ctrl, Ts)
    native.reset(np.zeros(2))
    nx = 6
    for i in range(nx):            # make P indefinite: the step reports it, never clamps
        native.c.z[nx + i * nx + i] = -1e-3
    native.step(Measurement(np.zeros(2)), Reference(np.zeros(2), np.zeros(2), np.zeros(2)), Ts)
    assert native.last_status == 4 and native.c.cov_events == 1


def test_no_heap_functions_in_objects(tmp_path):
    for robot in ("planar2", "carleton"):
        for src in sorted((GENERATED / robot).glob("*.c")):
            obj = tmp_path / f"{src.stem}.o"
            subprocess.run(["gcc", "-std=c99", "-O2", f"-I{CSRC}", f"-I{GENERATED / robot}", "-c",
                            str(src), "-o", str(obj)], check=True)
            syms = subprocess.run(["nm", str(obj)], capture_output=True, text=True).stdout.split()
            assert not {"malloc", "calloc", "realloc", "free"} & set(syms), src


DRIVER = r'''
#include <stdio.h>
#include <stdlib.h>
#include HEADER
#define CAT2(a, b) a##_##b
#define CAT(a, b) CAT2(a, b)
#define FN(x) CAT(PFX, x)
/* reads: steps, config bytes, theta, q0, lsb, has_noise, ref, noise, fault, hold;
 * writes: done, q, tau, z, status */
int main(int argc, char **argv)
{
    FILE *in = fopen(argv[1], "rb"), *out = fopen(argv[2], "wb");
    long steps; double lsb; int has_noise;
    static CTRL c; static CFG cfg;
    REAL theta[NP], q0[NJ], *ref, *noise, *lq, *lqd, *lt, *lz, *fault;
    unsigned char *hold; int *ls;
    long done; int nz = (int)(sizeof c.z / sizeof c.z[0]);
    (void)argc;
    if (!in || !out) return 2;
    if (fread(&steps, sizeof steps, 1, in) != 1 || fread(&cfg, sizeof cfg, 1, in) != 1
        || fread(theta, sizeof theta, 1, in) != 1 || fread(q0, sizeof q0, 1, in) != 1
        || fread(&lsb, sizeof lsb, 1, in) != 1 || fread(&has_noise, sizeof has_noise, 1, in) != 1)
        return 3;
    ref = malloc(sizeof(REAL) * 3 * NJ * (size_t)(steps + 1));
    noise = malloc(sizeof(REAL) * NJ * (size_t)steps);
    lq = malloc(sizeof(REAL) * NJ * (size_t)steps); lqd = malloc(sizeof(REAL) * NJ * (size_t)steps);
    lt = malloc(sizeof(REAL) * NJ * (size_t)steps); lz = malloc(sizeof(REAL) * (size_t)nz * (size_t)steps);
    fault = malloc(sizeof(REAL) * NJ * (size_t)steps); hold = malloc(NJ * (size_t)steps);
    ls = malloc(sizeof(int) * (size_t)steps);
    if (fread(ref, sizeof(REAL) * 3 * NJ, (size_t)(steps + 1), in) != (size_t)(steps + 1)) return 4;
    if (has_noise && fread(noise, sizeof(REAL) * NJ, (size_t)steps, in) != (size_t)steps) return 5;
    if (fread(fault, sizeof(REAL) * NJ, (size_t)steps, in) != (size_t)steps
        || fread(hold, NJ, (size_t)steps, in) != (size_t)steps) return 7;
    if (FN(CAT(KIND, init))(&c, &cfg) != 0) return 6;
    RESET;
    /* the plant "switches" to the same theta half-way: the switch path under the sanitizers */
    done = FN(CAT(KIND, simulate))(&c, steps, 1, theta, theta, steps / 2, ref,
                                   has_noise ? noise : NULL, lsb, fault, hold, q0, 10.0, lq, lqd,
                                   lt, 1, lz, ls);
    fwrite(&done, sizeof done, 1, out);
    fwrite(lq, sizeof(REAL) * NJ, (size_t)done, out);
    fwrite(lt, sizeof(REAL) * NJ, (size_t)done, out);
    fwrite(lz, sizeof(REAL) * (size_t)nz, (size_t)done, out);
    fwrite(ls, sizeof(int), (size_t)done, out);
    free(ref); free(noise); free(lq); free(lqd); free(lt); free(lz); free(fault); free(hold);
    free(ls);
    fclose(in); fclose(out);
    return 0;
}
'''


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.slow   # three sanitiser builds
@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
def test_closed_loop_under_asan_and_ubsan_matches_reference(controller, tmp_path):
    """The closed-loop equivalence run through a sequence of sensor faults (NaN, +-Inf, 1e300,
    a +1000 rad jump, a stuck sensor, a +1 rad jump), compiled
    with -fsanitize=address,undefined: same torques and statuses as the Python reference."""
    import dataclasses

    from pyadapt.studies.faults import fault_arrays
    robot = "carleton"
    kind = {"lee-khalil": "lk", "craig": "craig", "ekf": "ekf"}[controller]
    model, ctrl, traj, Ts = paper_setup(robot, controller)
    ctrl = type(ctrl)(model, dataclasses.replace(ctrl.cfg, y_jump=0.5, y_stuck=0.02,
                                                 reinit_after=50))
    ffi, lib = load_model_lib(robot)
    native = NativeController(model, ctrl, Ts)
    steps = 2500                                   # 5 s at 500 Hz
    fault, hold = np.zeros((steps, 2)), np.zeros((steps, 2), np.uint8)
    for start, (kind_, samples, joints) in zip(range(300, 2300, 250), [
            ("nan", 10, "0"), ("+inf", 1, "all"), ("-1e300", 5, "1"), ("jump+1000", 20, "0"),
            ("stuck", 100, "all"), ("jump+1", 40, "1"), ("-inf", 30, "all")]):
        f, h = fault_arrays(kind_, start, samples, steps, 2, joints)
        fault += f
        hold |= h
    t = np.arange(steps + 1) * Ts
    rq, rqd, rqdd = traj.evaluate(t)
    sensor = PositionSensor("uniform", seed=2)
    noise = np.array([sensor.measure(np.zeros(2)) for _ in range(steps)])
    blob = (np.array([steps], np.int64).tobytes() + bytes(ffi.buffer(native.cfg))
            + model.theta_true.astype(np.float64).tobytes() + rq[0].tobytes()
            + np.array([0.0]).tobytes() + np.array([1], np.int32).tobytes()
            + np.concatenate([rq, rqd, rqdd], axis=1).tobytes() + noise.tobytes()
            + fault.tobytes() + hold.tobytes())
    (tmp_path / "in.bin").write_bytes(blob)
    (tmp_path / "driver.c").write_text(DRIVER)
    reset = ("FN(lk_reset)(&c, q0, ref)" if kind == "lk" else f"FN({kind}_reset)(&c, q0)")
    exe = tmp_path / "driver"
    subprocess.run(["gcc", "-std=c99", "-g", "-O1", "-fsanitize=address,undefined",
                    "-fno-sanitize-recover=all", "-fno-omit-frame-pointer",
                    f'-DHEADER="{robot}_control.h"', f"-DPFX={robot}", f"-DKIND={kind}",
                    f"-DCTRL={robot}_{kind}", f"-DCFG={robot}_{kind}_config", "-DREAL=double",
                    "-DNP=3", "-DNJ=2", f"-DRESET={reset}", f"-I{CSRC}", f"-I{GENERATED / robot}",
                    str(tmp_path / "driver.c"), *map(str, sorted((GENERATED / robot).glob("*.c"))),
                    "-lm", "-o", str(exe)], check=True)
    proc = subprocess.run([str(exe), str(tmp_path / "in.bin"), str(tmp_path / "out.bin")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "runtime error" not in proc.stderr and "AddressSanitizer" not in proc.stderr
    raw = (tmp_path / "out.bin").read_bytes()
    done = int(np.frombuffer(raw[:8], np.int64)[0])
    assert done == steps
    nz = len(native.c.z)
    data = np.frombuffer(raw[8:8 + 8 * steps * (4 + nz)], np.float64)
    tau = data[steps * 2: steps * 4].reshape(steps, 2)
    status = np.frombuffer(raw[8 + 8 * steps * (4 + nz):], np.intc)
    py = simulate(model, ctrl, traj, PositionSensor("uniform", seed=2),
                  SimConfig(Ts=Ts, duration=steps * Ts), faults=(fault, hold))
    assert np.all(np.abs(tau - py.torque) <= 1e-9 * np.maximum(1, np.abs(py.torque)))
    np.testing.assert_array_equal(status, py.status)
    assert np.count_nonzero(status == 5) > 100 and status[-1] == 0
