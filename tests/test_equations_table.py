"""docs/equations.md against the code: every paper equation has one Python place and one C place,
and each place's docstring (Python) or comment (C) names the equation.

Like python-control's docstrings_test.py, the documentation is checked against the objects it
names: a row whose Python object, C function or equation reference is gone fails here."""
from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "docs" / "equations.md"
N_EQUATIONS = 26                                   # the paper's numbered equations
CONTROLLER_MODULES = ["controllers.lee_khalil", "controllers.craig", "controllers.ekf",
                      "controllers.base", "model"]
NONE = "—"

# "Eq. (13)", "Eq. 24", "Eqs. (13)-(14)", "Eqs. 9-12", "Eqs. (13)-(14), (18)-(26)",
# "Eqs. (13) and (14)"
_NUM = r"\(?\d+\)?"
_SEP = r"\s*(?:-|–|—|,|and|to)\s*"
_REF = re.compile(rf"\bEqs?\.\s*({_NUM}(?:{_SEP}{_NUM})*)")
_RANGE_SEPS = {"-", "–", "—", "to"}


def equation_numbers(text: str) -> set[int]:
    """Every equation number a text refers to as Eq. N / Eqs. N-M / lists of them."""
    found: set[int] = set()
    for m in _REF.finditer(text):
        parts = re.split(r"\s*(-|–|—|,|and|to)\s*", m.group(1))
        nums = [int(p.strip("()")) for p in parts[0::2]]
        found.add(nums[0])
        for sep, a, b in zip(parts[1::2], nums, nums[1:]):
            found.update(range(a, b + 1) if sep in _RANGE_SEPS and a <= b else (b,))
    return found


def test_equation_numbers_parser():
    assert equation_numbers("Eq. (13): T") == {13}
    assert equation_numbers("Eqs. (13)-(14), (18)-(21)") == {13, 14, 18, 19, 20, 21}
    assert equation_numbers("Eqs. 9-12 and H = [I 0 0] (Eq. 24)") == {9, 10, 11, 12, 24}
    assert equation_numbers("Eqs. (13)–(14)") == {13, 14}
    assert equation_numbers("Eqs. (18), (19), (21) */") == {18, 19, 21}
    assert equation_numbers("Eqs. (15) and (17)") == {15, 17}
    assert equation_numbers("Sec. 3.1, Eq. (4), ``G(s)``") == {4}
    assert equation_numbers("no equation (12) here") == set()


def _cell(text: str) -> str | None:
    """The single place of a cell (one backticked token), or None for '—'."""
    text = text.strip()
    if text == NONE:
        return None
    places = re.findall(r"`([^`]+)`", text)
    assert len(places) == 1 and text == f"`{places[0]}`", f"one place per cell, got {text!r}"
    return places[0]


def read_table(path: Path = TABLE) -> list[dict]:
    rows = []
    for line in path.read_text().splitlines():
        if not line.startswith("| ("):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        assert len(cells) == 5, f"5 columns expected: {line}"
        eq, what, py, c, notes = cells
        m = re.fullmatch(r"\((\d+)\)", eq)
        assert m, f"equation cell must read (N): {eq!r}"
        rows.append({"eq": int(m.group(1)), "what": what, "python": _cell(py), "c": _cell(c),
                     "notes": notes})
    return rows


ROWS = read_table()


def _id(row):
    return f"eq{row['eq']}"


def test_one_row_per_equation():
    eqs = [r["eq"] for r in ROWS]
    assert len(eqs) == len(set(eqs)), "an equation is listed twice"
    assert sorted(eqs) == list(range(1, N_EQUATIONS + 1))
    for r in ROWS:
        assert r["what"], f"Eq. ({r['eq']}): what it is"
        if r["python"] is None or r["c"] is None:
            assert r["notes"], f"Eq. ({r['eq']}): a missing place needs a reason in the notes"


# --- Python places -----------------------------------------------------------------------------
def resolve(place: str):
    """`pkg.module:Qual.name` -> the object, checked to be defined there (not re-exported)."""
    module_name, _, qualname = place.partition(":")
    assert qualname, f"{place!r}: module:qualified.name expected"
    obj = importlib.import_module(module_name)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    obj = inspect.unwrap(obj)
    assert getattr(obj, "__module__", None) == module_name, f"{place}: defined elsewhere"
    assert getattr(obj, "__qualname__", None) == qualname, f"{place}: defined elsewhere"
    return obj


def _spec_file(place: str) -> Path | None:
    if place.startswith("robots/") and place.endswith(".toml"):
        return ROOT / place
    return None


@pytest.mark.parametrize("row", [r for r in ROWS if r["python"]], ids=_id)
def test_python_place(row):
    place, n = row["python"], row["eq"]
    spec = _spec_file(place)
    if spec is not None:
        assert spec.is_file(), place
        assert n in equation_numbers(spec.read_text()), f"{place} does not name Eq. ({n})"
        return
    doc = inspect.getdoc(resolve(place)) or ""
    assert n in equation_numbers(doc), f"the docstring of {place} does not name Eq. ({n})"


# --- C places ----------------------------------------------------------------------------------
def c_function_text(path: Path, name: str) -> str:
    """The definition of C function `name` in `path` with the comment right above it."""
    src = path.read_text()
    defs = list(re.finditer(rf"^[A-Za-z_][\w \t*]*?\b{re.escape(name)}\s*\([^;{{]*\)\s*\{{",
                            src, re.M))
    assert len(defs) == 1, f"{len(defs)} definitions of {name} in {path.name}"
    start = defs[0].start()
    end = src.find("\n}", start)
    assert end > 0, f"{name}: no closing brace"
    body = src[start:end + 2]
    before = src[:start].rstrip()
    comment = before[before.rfind("/*"):] if before.endswith("*/") else ""
    return comment + "\n" + body


def emitter_method_text(path: Path, name: str) -> str:
    """The source of the emitter method `name` (docstring, emitted comments) with the comment
    lines right above it."""
    src = path.read_text()
    tree = ast.parse(src)
    found = [node for node in ast.walk(tree)
             if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == name]
    assert len(found) == 1, f"{len(found)} definitions of {name} in {path.name}"
    node = found[0]
    lines = src.splitlines()
    first = min([node.lineno] + [d.lineno for d in node.decorator_list]) - 1
    above = []
    for line in reversed(lines[:first]):
        if not line.strip().startswith("#"):
            break
        above.insert(0, line)
    return "\n".join(above + [ast.get_source_segment(src, node)])


def c_place_text(place: str) -> str:
    spec = _spec_file(place)
    if spec is not None:
        assert spec.is_file(), place
        return spec.read_text()
    file, _, name = place.partition(":")
    assert name, f"{place!r}: file:function expected"
    path = ROOT / file
    assert path.is_file(), place
    if file.startswith("csrc/"):
        return c_function_text(path, name)
    assert file.startswith("modelgen/emit") and file.endswith(".py"), \
        f"{place}: a C place is in csrc/ or a modelgen emitter"
    return emitter_method_text(path, name)


@pytest.mark.parametrize("row", [r for r in ROWS if r["c"]], ids=_id)
def test_c_place(row):
    place, n = row["c"], row["eq"]
    assert n in equation_numbers(c_place_text(place)), f"{place} does not name Eq. ({n})"


# --- converse: equations named in the controller modules' docstrings ----------------------------
def _docstrings(module) -> list[tuple[str, str]]:
    tree = ast.parse(Path(module.__file__).read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node)
            if doc:
                out.append((getattr(node, "name", module.__name__), doc))
    return out


@pytest.mark.parametrize("name", CONTROLLER_MODULES)
def test_docstring_equations_are_in_the_table(name):
    module = importlib.import_module(f"pyadapt.{name}")
    listed = {r["eq"] for r in ROWS}
    missing = {(where, n) for where, doc in _docstrings(module)
               for n in equation_numbers(doc) if n not in listed}
    assert not missing, f"pyadapt.{name}: equations not in docs/equations.md: {sorted(missing)}"


# --- the checks can fail -------------------------------------------------------------------------
def test_checks_reject_broken_rows(tmp_path):
    assert 9 not in equation_numbers(inspect.getdoc(resolve("pyadapt.controllers.craig:parameter_reset")))
    with pytest.raises(AttributeError):
        resolve("pyadapt.controllers.craig:Craig.no_such_method")
    with pytest.raises(AssertionError):
        resolve("pyadapt.controllers.craig:servo_acceleration")          # imported, defined in controller
    with pytest.raises(AssertionError):
        c_place_text("csrc/pa_craig.h:lk_law")
    assert 15 not in equation_numbers(c_place_text("csrc/pa_craig.h:servo_acceleration"))
    broken = tmp_path / "equations.md"
    broken.write_text(TABLE.read_text().replace("| (26) |", "| (25) |"))
    eqs = [r["eq"] for r in read_table(broken)]
    assert len(eqs) != len(set(eqs))
