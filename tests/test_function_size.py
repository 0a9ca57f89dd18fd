"""Functions a reader can hold: no function, method or closure in ``plant/``, ``backend/`` or ``app/``
is longer than ``MAX_LINES``, counted from its ``def`` line to its last line (docstring included)."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.test_layers import PACKAGES, ROOT

MAX_LINES = 60
# path:qualified name of each function allowed to be longer (none)
ALLOWED: set[str] = set()


def long_functions(root: Path = ROOT, limit: int = MAX_LINES) -> dict[str, int]:
    """``path:qualname`` -> lines of every function in the packages longer than ``limit``."""
    found: dict[str, int] = {}

    def visit(node: ast.AST, where: str, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = prefix + child.name
                if not isinstance(child, ast.ClassDef) and child.end_lineno - child.lineno + 1 > limit:
                    found[f"{where}:{name}"] = child.end_lineno - child.lineno + 1
                visit(child, where, name + ".")
            else:
                visit(child, where, prefix)

    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            visit(ast.parse(path.read_text(), str(path)), path.relative_to(root).as_posix(), "")
    return found


def test_no_function_is_longer_than_the_limit():
    found = long_functions()
    assert {k: n for k, n in found.items() if k not in ALLOWED} == {}, \
        f"split these into named pieces of at most {MAX_LINES} lines"
    assert ALLOWED <= set(found), f"no longer too long, take them off ALLOWED: {sorted(ALLOWED - set(found))}"


def test_a_long_function_a_method_and_a_closure_are_caught_and_one_at_the_limit_is_not(tmp_path):
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_LINES - 1))     # with its def: MAX_LINES lines
    (tmp_path / "plant").mkdir()
    (tmp_path / "plant" / "m.py").write_text(
        f"def fits():\n{body}\n\ndef over():\n{body}    return 0\n\n\n"
        f"class C:\n    def method(self):\n{body.replace('    ', '        ')}        return 0\n\n"
        f"    def outer(self):\n        def inner():\n{body.replace('    ', '            ')}            return 0\n")
    for pkg in PACKAGES[1:]:
        (tmp_path / pkg).mkdir()
    found = long_functions(tmp_path)
    assert found == {"plant/m.py:over": MAX_LINES + 1, "plant/m.py:C.method": MAX_LINES + 1,
                     "plant/m.py:C.outer.inner": MAX_LINES + 1, "plant/m.py:C.outer": MAX_LINES + 2}
