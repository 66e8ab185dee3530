"""modelgen: robot spec -> symbolic dynamics (SymPy) -> allocation-free C99 kernels."""

from .version import __version__
from .errors import SpecError
from .spec import load_spec
from .derive import derive
from .emit import build, render

__all__ = ["SpecError", "load_spec", "derive", "build", "render", "__version__"]
