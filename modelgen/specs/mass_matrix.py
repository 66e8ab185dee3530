"""`[model]` of kind "mass-matrix": M(q) as a matrix of expressions and the potential energy,
with `[parameters.<name>]` tables (true, initial, bounds) for the unknowns."""
from __future__ import annotations

import sympy as sp

from ..errors import SpecError
from .common import Parameter, _finite_number, _identifier, _unknown_keys, parse_expression

PARAMETER_KEYS = {"true", "initial", "bounds", "description"}

def _load_mass_matrix_model(path, model: dict, joints, symbols) -> dict:
    _unknown_keys(path, "model", model, {"kind", "mass_matrix", "potential"})
    if "mass_matrix" not in model:
        raise SpecError(path, "model.mass_matrix", "missing required key")
    rows = model["mass_matrix"]
    n = len(joints)
    if not isinstance(rows, list) or not all(isinstance(r, list) for r in rows):
        raise SpecError(path, "model.mass_matrix", "expected a list of rows (list of lists of strings)")
    if len(rows) != n:
        raise SpecError(path, "model.mass_matrix",
                        f"has {len(rows)} rows but there are {n} joints")
    matrix = []
    for i, row in enumerate(rows):
        if len(row) != n:
            raise SpecError(path, f"model.mass_matrix[{i}]",
                            f"has {len(row)} entries but there are {n} joints")
        matrix.append(tuple(parse_expression(path, f"model.mass_matrix[{i}][{j}]", e, symbols)
                            for j, e in enumerate(row)))
    for i in range(n):
        for j in range(i + 1, n):
            if sp.simplify(matrix[i][j] - matrix[j][i]) != 0:
                raise SpecError(path, f"model.mass_matrix[{i}][{j}]",
                                f"M is not symmetric: M[{i}][{j}] = {matrix[i][j]} but "
                                f"M[{j}][{i}] = {matrix[j][i]}")
    potential = parse_expression(path, "model.potential", model.get("potential", "0"), symbols)
    return {"mass_matrix": tuple(matrix), "potential": potential}

def _load_parameters(path, table) -> tuple[Parameter, ...]:
    if not isinstance(table, dict) or not table:
        raise SpecError(path, "parameters", "expected at least one [parameters.<name>] table")
    params = []
    for name, entry in table.items():
        key = f"parameters.{name}"
        _identifier(path, key, name)
        if not isinstance(entry, dict):
            raise SpecError(path, key, "expected a table with keys true, initial, bounds")
        _unknown_keys(path, key, entry, PARAMETER_KEYS)
        if not isinstance(entry.get("description", ""), str):
            raise SpecError(path, f"{key}.description", "expected a string")
        for required in ("true", "initial", "bounds"):
            if required not in entry:
                raise SpecError(path, f"{key}.{required}", "missing required key")
        true = _finite_number(path, f"{key}.true", entry["true"])
        initial = _finite_number(path, f"{key}.initial", entry["initial"])
        bounds = entry["bounds"]
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise SpecError(path, f"{key}.bounds", "expected a list of two numbers [a, b]")
        lo = _finite_number(path, f"{key}.bounds[0]", bounds[0])
        hi = _finite_number(path, f"{key}.bounds[1]", bounds[1])
        if not lo < hi:
            raise SpecError(path, f"{key}.bounds", f"lower bound {lo} must be below upper bound {hi}")
        if not lo <= initial <= hi:
            raise SpecError(path, f"{key}.initial", f"{initial} lies outside its bounds [{lo}, {hi}]")
        if not lo <= true <= hi:
            raise SpecError(path, f"{key}.true", f"{true} lies outside its bounds [{lo}, {hi}]")
        params.append(Parameter(name, true, initial, (lo, hi)))
    return tuple(params)


