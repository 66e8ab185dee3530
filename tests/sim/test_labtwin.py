"""Lab twin of the Carleton robot: each effect against its stated value; the experiment CLI."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from pyadapt.sim.labtwin import LabTwin, TwinConfig
from pyadapt.model import load_robot


@pytest.fixture(scope="module")
def carleton():
    return load_robot("carleton")


def test_resolver_quantisation_step(carleton):
    twin = LabTwin(carleton, TwinConfig(resolver_noise_lsb=[0.0, 0.0]))
    lsb = 2 * math.pi / 4096
    assert twin.position_lsb == pytest.approx(lsb)
    qs = np.linspace(-1, 1, 2001)
    ys = np.array([twin.resolver(twin.initial_state([q, -q]))[0] for q in qs])
    assert np.allclose(ys / lsb, np.round(ys / lsb), atol=1e-9)
    assert np.abs(ys - qs).max() <= lsb / 2 + 1e-12
    assert len(np.unique(np.round(ys / lsb))) == pytest.approx(2 / lsb, abs=2)


def test_dac_resolution_and_saturation(carleton):
    twin = LabTwin(carleton)
    step = 1.7 * 10.0 / 4096                       # 12 bits over +-5 V at 1.7 Nm/V
    taus = np.linspace(-12, 12, 40001)            # finer than one DAC step
    out = np.array([twin.dac([t, -t])[0] for t in taus])
    assert np.abs(out).max() == pytest.approx(8.5, abs=step / 2)
    inside = np.abs(taus) < 8.4
    assert np.abs(out[inside] - taus[inside]).max() <= step / 2 + 1e-12
    levels = np.unique(np.round(out / step))
    assert np.allclose(np.diff(levels), 1.0)      # every DAC code reachable, one code apart


def test_tachometer_adc(carleton):
    twin = LabTwin(carleton, TwinConfig(tach_noise=0.0))
    s = twin.initial_state([0.0, 0.0])
    s[4:6] = [1.2345, 20.0]                        # motor velocities (mode on: [qm, ql, vm, vl])
    v = twin.tachometer(s)
    lsb = 20.0 / 4096
    assert v[0] == pytest.approx(lsb * round(1.2345 / lsb))
    assert v[1] == pytest.approx(10.0, abs=lsb)   # clipped at the ADC's full scale


@pytest.mark.slow   # a long lab-twin run
def test_structural_mode_frequency(carleton):
    """Free vibration of the motor-link deflection rings at the stated frequency."""
    cfg = TwinConfig(friction=False, mode_zeta=[0.0, 0.0])
    twin = LabTwin(carleton, cfg)
    s = twin.initial_state([0.0, 0.0])
    s[0] += 1e-4                                   # deflect motor 1
    Ts, n = 2e-4, 8192
    d = np.empty(n)
    for k in range(n):
        d[k] = s[0] - s[2]
        s = twin.integrate(s, np.zeros(2), Ts)
    spec = np.abs(np.fft.rfft(d - d.mean()))
    freqs = np.fft.rfftfreq(n, Ts)
    f_peak = freqs[spec.argmax()]
    assert f_peak == pytest.approx(cfg.mode_hz[0], rel=0.03)


def test_rigid_equivalent_is_the_bundled_model(carleton):
    """Without mode and friction the twin's dynamics are the spec's Eqs. (5)-(6)."""
    twin = LabTwin(carleton, TwinConfig(mode=False, friction=False))
    s = np.array([0.3, -0.2, 0.5, -0.4])
    tau = np.array([1.0, -0.5])
    acc = twin.derivative(s, tau)[2:]
    ref = carleton.forward_dynamics(s[:2], s[2:], tau, carleton.theta_true)
    np.testing.assert_allclose(acc, ref, rtol=1e-12)


@pytest.mark.slow   # the whole lab study, quick form: minutes
def test_reproduce_experiments_quick(tmp_path):
    out = tmp_path / "exp"
    proc = subprocess.run([sys.executable, "-m", "pyadapt.cli", "reproduce", "--experiments",
                           "--quick", "--backend", "c", "--out", str(out), "--no-progress"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "experiments.json").read_text())
    ids = [r["id"] for r in data["runs"]]
    for needed in ("lk-g0.3", "lk-g0.05", "lk-g2", "craig-g0.1", "craig-g0.05", "ekf"):
        assert needed in ids
    keys = {"id", "controller", "gamma", "peak_error", "steady_error_bounds", "torque_hf_rms",
            "saturation_fraction", "mode_energy", "diverged"}
    by = {r["id"]: r for r in data["runs"]}
    for r in data["runs"]:
        assert keys <= set(r)
    # orderings the twin reproduces: Craig's and the EKF's torques are far cleaner than
    # Lee-Khalil's, whose high-gain observer excites link 2's structural mode
    assert np.mean(by["lk-g0.3"]["torque_hf_rms"]) > 10 * np.mean(by["craig-g0.1"]["torque_hf_rms"])
    assert by["lk-g0.3"]["mode_energy"][1] > 100 * by["craig-g0.1"]["mode_energy"][1]
    assert (out / "report.md").read_text().count("holds") >= 5
    assert (out / "figures" / "overlay_link2.png").exists()


@pytest.mark.parametrize("controller,gamma", [("lee-khalil", 0.3), ("craig", 0.1),
                                              pytest.param("ekf", None, marks=pytest.mark.slow)])
def test_lab_backends_agree(controller, gamma):
    from pyadapt.studies.lab import LabRun, run_lab
    run = LabRun("x", controller, gamma, duration=2.0, pd_seconds=0.5)
    py, c = run_lab(run, "python"), run_lab(run, "c")
    assert len(py["t"]) == len(c["t"]) == 1000
    np.testing.assert_allclose(c["tau_cmd"], py["tau_cmd"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(c["theta_hat"], py["theta_hat"], rtol=1e-9, atol=1e-9)
