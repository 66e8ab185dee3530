"""The import layering: spec -> model (derivation) -> emit -> generated C -> runtime -> bindings
-> studies, one way. `modelgen` never imports `pyadapt`, and the project's modules import each
other without a cycle.

Two readings of the imports:

* static: every `import` / `from ... import` statement of every module (function-level and
  `TYPE_CHECKING` ones included), resolved to the project's modules with `ast`; an import of a
  name that a package's `__init__` defines is an arrow to that `__init__`;
* at run time: each `modelgen` module imported on its own in a child of a fresh interpreter (one
  `fork` per module from an interpreter that has imported only third-party libraries), then
  the project modules in its `sys.modules` listed.
"""
from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("modelgen", "pyadapt")


def project_modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the project's packages."""
    mods = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = f
    return mods


def _resolve(target: str, mods) -> str | None:
    """The project module that `target` (a module, or module.name) names; None if external."""
    while target and target not in mods:
        target = target.rpartition(".")[0]
    return target or None


def import_graph() -> dict[str, dict[str, int]]:
    """module -> {imported project module: line of the first such import}."""
    mods = project_modules()
    graph = {}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges: dict[str, int] = {}
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = package.split(".")
                    parts = parts[:len(parts) - (node.level - 1)]
                    module = ".".join(parts + ([node.module] if node.module else []))
                else:
                    module = node.module
                # `from pkg import sub` names the submodule pkg.sub if there is one
                targets = [f"{module}.{alias.name}" for alias in node.names]
            else:
                continue
            for target in targets:
                dep = _resolve(target, mods)
                if dep is not None and dep != name:
                    edges[dep] = min(edges.get(dep, node.lineno), node.lineno)
        graph[name] = edges
    return graph


def find_cycle(graph) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None."""
    state = {}   # 1: on the current path, 2: done
    path = []

    def visit(v):
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return path[path.index(w):] + [w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        state[v] = 2
        path.pop()
        return None

    for v in sorted(graph):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return None


def test_modelgen_never_imports_pyadapt_statically():
    graph, mods = import_graph(), project_modules()
    back = [f"{mods[m].relative_to(ROOT)}:{line}: {m} imports {dep}"
            for m, edges in sorted(graph.items()) if m.split(".")[0] == "modelgen"
            for dep, line in sorted(edges.items()) if dep.split(".")[0] == "pyadapt"]
    assert not back, "modelgen must not import pyadapt:\n" + "\n".join(back)


def test_import_graph_has_no_cycles():
    graph = import_graph()
    assert sum(map(len, graph.values())) > 50   # the reading found the project's imports
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


# pyadapt's rooms, bottom to top: a module imports only from its own room or the ones below.
PYADAPT_LAYERS = ("core", "controllers", "native", "sim", "studies", "cli")


def layer_of(module: str) -> int:
    """-1 for modelgen; pyadapt's top-level modules (paths, status, integrate, model,
    trajectories, metrics) are the core, each subpackage its room, pyadapt.cli the top."""
    parts = module.split(".")
    if parts[0] == "modelgen":
        return -1
    room = parts[1] if len(parts) > 1 else "core"
    return PYADAPT_LAYERS.index(room) if room in PYADAPT_LAYERS else 0


def upward_imports(graph) -> list[str]:
    return [f"{m} imports {dep}" for m, edges in sorted(graph.items())
            for dep in sorted(edges) if layer_of(dep) > layer_of(m)]


def test_pyadapt_rooms_import_only_downwards():
    graph = import_graph()
    rooms = {layer_of(m) for m in graph if m.startswith("pyadapt.")}
    assert rooms == set(range(len(PYADAPT_LAYERS))), rooms   # every room has modules
    up = upward_imports(graph)
    assert not up, ("core < controllers < native < sim < studies < cli; upward imports:\n"
                    + "\n".join(up))


def test_upward_imports_are_found():
    graph = {"pyadapt.model": {"pyadapt.sim.simulate": 3}, "pyadapt.sim.simulate": {},
             "pyadapt.studies.lab": {"pyadapt.model": 1, "pyadapt.cli": 2}, "pyadapt.cli": {}}
    assert upward_imports(graph) == ["pyadapt.model imports pyadapt.sim.simulate",
                                     "pyadapt.studies.lab imports pyadapt.cli"]


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b": 1}, "b": {}, "c": {"a": 1, "b": 1}}) is None


# Runs in a fresh interpreter: imports only third-party libraries (to share them with the
# children), then forks one child per module; each child imports its module and reports the
# project modules then in sys.modules.
_DRIVER = r"""
import importlib, json, os, sys
modules, packages = json.loads(sys.argv[1]), tuple(json.loads(sys.argv[2]))

def ours():
    return sorted(m for m in sys.modules if m.split(".")[0] in packages)

for dep in ("numpy", "sympy", "casadi"):
    try:
        importlib.import_module(dep)
    except ImportError:
        pass
assert not ours(), ours()
report = {}
for mod in modules:
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            importlib.import_module(mod)
            msg = {"loaded": ours()}
        except BaseException as exc:
            msg = {"error": f"{type(exc).__name__}: {exc}"}
        os.write(w, json.dumps(msg).encode())
        os._exit(0)
    os.close(w)
    with os.fdopen(r) as f:
        report[mod] = json.loads(f.read() or '{"error": "child died"}')
    os.waitpid(pid, 0)
print(json.dumps(report))
"""


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_each_modelgen_module_alone_pulls_in_no_pyadapt():
    modules = sorted(m for m in project_modules() if m.split(".")[0] == "modelgen")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]),
        "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", _DRIVER, json.dumps(modules),
                           json.dumps(PACKAGES)], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert sorted(report) == modules
    errors = {m: r["error"] for m, r in report.items() if "error" in r}
    assert not errors, errors
    for mod, r in report.items():
        assert mod in r["loaded"]
        pulled = [m for m in r["loaded"] if m.split(".")[0] == "pyadapt"]
        assert not pulled, f"importing {mod} loads {pulled}"


def test_lazy_package_attributes_are_the_functions_even_after_submodule_imports():
    """`modelgen.derive` etc. are loaded on first use (PEP 562); importing the submodules first
    (as any emitter does) must not replace them with a module of the same name."""
    import importlib
    import pkgutil

    import modelgen
    for info in pkgutil.iter_modules(modelgen.__path__):   # every submodule, as a build does
        importlib.import_module(f"modelgen.{info.name}")
    for name in modelgen.__all__:
        value = getattr(modelgen, name)
        assert not isinstance(value, type(modelgen)), name
    assert callable(modelgen.derive) and callable(modelgen.load_spec)
