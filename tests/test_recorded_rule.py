"""The suite keeps its rule for recorded numbers (tests/README.md): a float read from a
file under ``tests/data`` or ``docs`` is compared with a fresh result within a stated
tolerance (``recorded.assert_recorded``), never exactly, because the file was computed on
one CPU. This scans every test module: a function that reads such a file (through a
module-level path under ``data`` or ``docs``, or a helper of the module that does) must
not compare arrays exactly (``assert_array_equal``, ``array_equal``, ``tobytes``, a
digest), unless ``EXACT_ON_PURPOSE`` names it with its reason (what it compares exactly
is not a float computed on some CPU). An ``assert x == y`` cannot be told apart from a
comparison of names, seeds, counts or configs by reading; the README's rule covers it.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
EXACT_CALLS = {"assert_array_equal", "array_equal", "tobytes", "hexdigest", "sha256", "digest"}

# (module, function): why exact equality holds on every CPU there.
EXACT_ON_PURPOSE = {
    ("fara_gym/test_vector_env.py", "test_env_reproduces_the_numbers_recorded_before_the_core"):
        "assert_array_equal only on the non-float arrays (flags, reasons); floats go through "
        "assert_recorded",
}


def _names(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}


def _tainted(fn: ast.FunctionDef, recorded: set[str]) -> set[str]:
    """``recorded`` and the function's local names assigned from what it read."""
    tainted = set(recorded)
    for node in ast.walk(fn):
        if isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)) and node.value is not None \
                and _names(node.value) & tainted:
            for target in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                tainted |= {n.id for n in ast.walk(target) if isinstance(n, ast.Name)}
    return tainted


def _recorded_names(tree: ast.Module) -> set[str]:
    """Module-level names bound to a path under ``data`` or ``docs`` (or built from one),
    and the module's functions that read through them."""
    names: set[str] = set()
    changed = True
    while changed:
        changed = False
        for node in tree.body:
            targets, value = [], None
            if isinstance(node, ast.Assign):
                targets, value = [n.id for t in node.targets for n in ast.walk(t)
                                  if isinstance(n, ast.Name)], node.value
            elif isinstance(node, ast.FunctionDef):
                targets, value = [node.name], node
            if value is None or set(targets) <= names:
                continue
            under = isinstance(node, ast.Assign) and any(
                isinstance(c, ast.Constant) and c.value in ("data", "docs") for c in ast.walk(value))
            if under or _names(value) & names:
                names |= set(targets)
                changed = True
    return names


def _called(node: ast.AST) -> list[tuple[int, str]]:
    return [(n.lineno, n.func.attr if isinstance(n.func, ast.Attribute) else getattr(n.func, "id", ""))
            for n in ast.walk(node) if isinstance(n, ast.Call)]


def _exact_helpers(tree: ast.Module) -> set[str]:
    """EXACT_CALLS and the module's functions that make one (a digest helper, say)."""
    exact, changed = set(EXACT_CALLS), True
    while changed:
        found = {fn.name for fn in tree.body if isinstance(fn, ast.FunctionDef)
                 and any(name in exact for _, name in _called(fn))}
        changed, exact = not found <= exact, exact | found
    return exact


def _exact_uses(fn: ast.FunctionDef, recorded: set[str], exact: set[str]) -> list[str]:
    if not _names(fn) & recorded:
        return []
    return [f"line {line}: {name}" for line, name in _called(fn) if name in exact]


def violations() -> dict[str, list[str]]:
    out = {}
    for path in sorted(TESTS.rglob("test_*.py")):
        tree = ast.parse(path.read_text())
        recorded, exact = _recorded_names(tree), _exact_helpers(tree)
        module = path.relative_to(TESTS).as_posix()
        for fn in ast.walk(tree):
            if isinstance(fn, ast.FunctionDef) and fn.name.startswith("test") and \
                    (module, fn.name) not in EXACT_ON_PURPOSE:
                uses = _exact_uses(fn, recorded - {fn.name}, exact)
                if uses:
                    out[f"{module}::{fn.name}"] = uses
    return out


def test_no_recorded_float_is_compared_exactly():
    assert violations() == {}


def test_the_scan_finds_an_exact_comparison_with_a_recorded_file(tmp_path, monkeypatch):
    bad = ('from pathlib import Path\nimport numpy as np\nDATA = Path(__file__).parent / "data"\n'
           'def _load():\n    return np.load(DATA / "x.npz")["x"]\n'
           'def test_bad():\n    x = _load()\n    np.testing.assert_array_equal(x, 1.0)\n'
           'def test_bad_hash():\n    assert hashlib.sha256(np.zeros(3).tobytes()) == _load()\n'
           'def test_fine():\n    np.testing.assert_array_equal(np.zeros(3), 0.0)\n')
    (tmp_path / "test_bad.py").write_text(bad)
    monkeypatch.setattr(sys.modules[__name__], "TESTS", tmp_path)
    assert set(violations()) == {"test_bad.py::test_bad", "test_bad.py::test_bad_hash"}
