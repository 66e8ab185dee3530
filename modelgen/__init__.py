"""modelgen: robot spec -> symbolic dynamics (SymPy) -> allocation-free C99 kernels."""

__version__ = "0.1.0"

from .errors import SpecError  # noqa: E402
from .spec import load_spec  # noqa: E402
from .derive import derive  # noqa: E402
from .emit import build, render  # noqa: E402

__all__ = ["SpecError", "load_spec", "derive", "build", "render", "__version__"]
