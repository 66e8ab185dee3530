import numpy as np
import pytest

BUNDLED = ["planar2", "carleton", "arm3", "ur5", "panda"]
SERIAL = ["arm3", "ur5", "panda"]   # kinds serial / urdf (CasADi RNEA derivation)


def pytest_addoption(parser):
    parser.addoption("--update-golden", action="store_true",
                     help="regenerate generated/ instead of comparing against it")


@pytest.fixture
def update_golden(request):
    return request.config.getoption("--update-golden")


@pytest.fixture(params=BUNDLED)
def robot(request):
    from pyadapt.model import load_robot
    return load_robot(request.param)


def random_states(model, count, seed):
    """Seeded random (q, qd, v, a) tuples."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (rng.uniform(-np.pi, np.pi, model.n), rng.normal(0, 2, model.n),
               rng.normal(0, 2, model.n), rng.normal(0, 5, model.n))


def perturbed_theta(model, rng):
    """True parameters scaled by random factors: 0.7..1.5 for the paper's lumped parameters;
    0.95..1.1 for grouped base parameters of serial robots, which keep M positive definite
    only near the truth."""
    spread = (0.95, 1.1) if model.spec.kind in ("serial", "urdf") else (0.7, 1.5)
    return model.theta_true * rng.uniform(*spread, model.p)
