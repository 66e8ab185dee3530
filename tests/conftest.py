import numpy as np
import pytest

BUNDLED = ["planar2", "carleton", "arm3", "ur5", "panda", "scara4", "so101"]
SERIAL = ["arm3", "ur5", "panda"]   # kinds serial / urdf (CasADi RNEA derivation)
BIG = ("ur5", "panda", "so101")     # URDF-size models: their compiles and runs take the longest


def slow_when(values, is_slow, unpack=True):
    """Parametrize values (tuples for several argnames unless unpack=False), each marked `slow`
    when is_slow(value): deselected by the default `pytest`, run by
    `pytest -m "slow or not slow"` (CI)."""
    def param(v, marks=()):
        if unpack and isinstance(v, tuple):
            return pytest.param(*v, marks=marks)
        return pytest.param(v, marks=marks)
    return [param(v, pytest.mark.slow) if is_slow(v) else param(v) for v in values]


def run_cli(capsys, main, *args):
    """(exit code, stdout, stderr) of a CLI's main(argv), in this process."""
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def pytest_addoption(parser):
    parser.addoption("--update-golden", action="store_true",
                     help="regenerate generated/ instead of comparing against it")


@pytest.fixture
def update_golden(request):
    return request.config.getoption("--update-golden")


@pytest.fixture(params=slow_when(BUNDLED, lambda r: r in BIG))
def robot(request):
    from pyadapt.model import load_robot
    return load_robot(request.param)


def random_states(model, count, seed):
    """Seeded random (q, qd, v, a) tuples."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (rng.uniform(-np.pi, np.pi, model.n), rng.normal(0, 2, model.n),
               rng.normal(0, 2, model.n), rng.normal(0, 5, model.n))


def perturbed_theta(model, rng, q=None):
    """True parameters scaled by random factors: 0.7..1.5 for the paper's lumped parameters;
    0.95..1.1 for grouped base parameters of serial robots, which keep M positive definite
    only near the truth. With q: redrawn until M(q) keeps at least half its smallest
    eigenvalue at the truth (light wrists, so101, lose it even at +-5 %)."""
    spread = (0.95, 1.1) if model.spec.kind in ("serial", "urdf") else (0.7, 1.5)
    floor = None if q is None else 0.5 * np.linalg.eigvalsh(model.mass_matrix(q, model.theta_true)).min()
    for _ in range(1000):
        th = model.theta_true * rng.uniform(*spread, model.p)
        if floor is None or np.linalg.eigvalsh(model.mass_matrix(q, th)).min() > floor:
            return th
    return th


def rel(x, ref):
    """max |x - ref| / max(1, max |ref|)."""
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    return float(np.abs(x - ref).max() / max(1.0, np.abs(ref).max()))


class Worst:
    """Largest relative error per check over all states; asserted once at the end of a test
    against `tol` (or a per-check tolerance given to verify)."""

    def __init__(self, label="", tol=1e-9):
        self.label, self.tol, self.errors = label, tol, {}

    def __call__(self, check, x, ref):
        self.errors[check] = max(self.errors.get(check, 0.0), rel(x, ref))

    def verify(self, tolerances=None):
        tolerances = tolerances or {}
        report = ", ".join(f"{c} {e:.1e}" for c, e in self.errors.items())
        print(f"\n[{self.label}] {report}")
        bad = {c: e for c, e in self.errors.items() if e > tolerances.get(c, self.tol)}
        assert not bad, f"{self.label}: errors above tolerance: {bad} (all: {report})"
        return self.errors
