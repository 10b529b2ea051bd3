"""Nothing in the package is specific to the reference loader (issue: second machine).

Every numeric literal in the package's code (docstrings and comments excluded) is checked against
the reference loader's published numbers (thesis Tables A.2–A.5, A.7, A.13). The only exceptions
are documented, source-tagged constant sets (STYLE.md: "published coefficient sets as documented
module-level constants"), listed here by name.
"""

from __future__ import annotations

import ast
from pathlib import Path

import dynweisys

# Table A.2-A.5 and A.7/A.13 values that would only appear in code if it knew the reference loader
# (generic numbers such as 0.25 or 0.05 are not listed: they are too common to tell anything).
REFERENCE_NUMBERS = {2.95, 0.415, 1.16, 1.59, 0.227, 0.229, 1.413, 1.913, 2.724, 0.991, 0.621, 0.915, 1.495, 1.135,
                     1.665, 541.5, 339.98, 341.8, 77.5, 1.524, 0.395, 0.1465, 166.20951, 1.47337, 0.513, -0.574, 0.317,
                     0.5744, -1.0144, -0.246, -0.535, -0.64, 1.167, 1.202, 1.7508, 0.3005, 22850.0, 111400.0}
ALLOWED_ASSIGNMENTS = {"A7_CALIBRATION"}  # payload.py: the thesis' A.7 example, tagged with its source


def _docstring_nodes(tree):
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            body = getattr(node, "body", [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            out.add(id(node.value))  # attribute docstrings
    return out


def _allowed_nodes(tree):
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id in ALLOWED_ASSIGNMENTS for t in node.targets):
            out.update(id(n) for n in ast.walk(node.value))
    return out


def test_no_reference_loader_constants_in_the_package():
    root = Path(dynweisys.__file__).parent
    hits = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text())
        skip = _docstring_nodes(tree) | _allowed_nodes(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and isinstance(node.operand, ast.Constant):
                val, ref = node.operand.value, node.operand
                if isinstance(val, (int, float)) and -val in REFERENCE_NUMBERS and id(ref) not in skip:
                    hits.append(f"{path.relative_to(root)}:{node.lineno}: -{val}")
                skip.add(id(ref))
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and id(node) not in skip:
                v = node.value
                if isinstance(v, (int, float)) and not isinstance(v, bool) and float(v) in REFERENCE_NUMBERS:
                    hits.append(f"{path.relative_to(root)}:{node.lineno}: {v}")
                if isinstance(v, str) and "jd683" in v and path.name != "machine.py":
                    hits.append(f"{path.relative_to(root)}:{node.lineno}: {v!r}")
    assert not hits, "reference-loader constants in the package:\n" + "\n".join(hits)


def test_the_check_can_fail(tmp_path):
    """The scanner finds a planted constant (so the test above is not vacuous)."""
    tree = ast.parse("def f():\n    '''doc 2.95'''\n    return 2.95 * x\n")
    skip = _docstring_nodes(tree)
    found = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and id(n) not in skip and n.value == 2.95]
    assert found == [2.95]


HARNESS = {"cli.py", "demo.py", "benchmark.py", "gap/harness.py"}  # may run the plant (documented)


def test_the_wall_estimator_and_calibration_never_touch_the_simulator():
    """No estimator or calibration module imports dynweisys.sim or reads a ground-truth file."""
    root = Path(dynweisys.__file__).parent
    offenders = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel.startswith("sim/") or rel in HARNESS:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                mod = ("." * node.level) + (node.module or "")
                names = [a.name for a in node.names]
                if ".sim" in mod or mod.startswith("sim") or "dynweisys.sim" in mod or (mod in (".", "..") and "sim" in names):
                    offenders.append(f"{rel}: from {mod} import {names}")
                if "load_ground_truth" in names or "GroundTruth" in names:
                    offenders.append(f"{rel}: imports {names} from {mod}")
            elif isinstance(node, ast.Import):
                offenders += [f"{rel}: import {a.name}" for a in node.names if a.name.startswith("dynweisys.sim")]
    assert not offenders, "\n".join(offenders)
