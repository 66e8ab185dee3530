"""Every straight-line regressor form of a serial robot gives the same numbers: Y theta + Y0
and Y^T w from the torque graph ("graph"), Y^T w by virtual power ("power"), the dense
products ("dense"), and products_dynamics' Y theta with M a from its M ("M a"), against
M a + C v + G + friction and Y^T w of the dense Y, on robots with every kind of joint, axis
and parameter set (the cases of test_looped.py)."""
import casadi as cs
import numpy as np
import pytest

from modelgen.rnea import derive_serial

from test_looped import CASES, _spec


@pytest.mark.parametrize("source,mode", CASES,
                         ids=[f"{s.stem}-{(m or 'spec').strip(chr(34))[:8]}" for s, m in CASES])
def test_every_regressor_form_gives_the_same_products(tmp_path, source, mode):
    d = derive_serial(_spec(tmp_path, source, "forms", mode))
    syms = [cs.vertcat(*s) for s in (d.q, d.qd, d.v, d.a, d.theta, d.w)]
    a, v = cs.vertcat(*d.a), cs.vertcat(*d.v)
    torque = cs.mtimes(d.M, a) + cs.mtimes(d.C, v) + d.G + d.friction
    ytw = cs.mtimes(d.Y.T, cs.vertcat(*d.w))
    forms = d.regressor_forms()
    assert set(forms) == {"graph", "power", "dense"}
    outputs = [torque, ytw, d.products_torque()]
    for tau_form, phi_form in forms.values():
        outputs += [tau_form, phi_form]
    f = cs.Function("forms", syms, [cs.densify(e) for e in outputs])
    truth = np.array([p.true for p in d.spec.parameters])
    rng = np.random.default_rng(11)
    for _ in range(5):
        vals = [rng.normal(0, 1, d.n) for _ in range(4)]
        vals += [truth * rng.uniform(0.5, 2.0, d.p), rng.normal(0, 1, d.n)]
        got = [np.array(x).ravel() for x in f(*vals)]
        tau, phi = got[0], got[1]
        scale_tau, scale_phi = max(1.0, np.abs(tau).max()), max(1.0, np.abs(phi).max())
        assert np.abs(got[2] - tau).max() <= 1e-12 * scale_tau          # "M a"
        for k in range(3, len(got), 2):
            assert np.abs(got[k] - tau).max() <= 1e-12 * scale_tau
            assert np.abs(got[k + 1] - phi).max() <= 1e-12 * scale_phi
