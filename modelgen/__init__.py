"""modelgen: robot spec -> symbolic dynamics (SymPy) -> allocation-free C99 kernels.

`import modelgen` is light: the spec reader, the derivation and the emitters (and so SymPy,
CasADi and the URDF parser) are imported by the first use of `load_spec`, `derive`, `build` or
`render` (PEP 562), so a process that only reads modelgen's artefacts never loads them."""

from .version import __version__
from .errors import SpecError

_LAZY = {"load_spec": "specs", "derive": "derivation", "build": "emit", "render": "emit"}

__all__ = ["SpecError", "load_spec", "derive", "build", "render", "__version__"]


def __getattr__(name):
    if name in _LAZY:
        import importlib
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'modelgen' has no attribute {name!r}")
