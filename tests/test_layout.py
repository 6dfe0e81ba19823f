"""The code's shape: no class over MAX_CLASS_LINES and no function over
MAX_FUNCTION_LINES in hopper/ or kernels/, unless listed in LONG with its reason.

A function's lines are its own: the functions and classes defined inside it
count for themselves (a kernel factory of kernels/ is a list of kernels per
scalar type, each of which is measured).  Docstrings count, blank lines do not.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_CLASS_LINES = 250
MAX_FUNCTION_LINES = 80

LONG = {
    "hopper/render.py::render_movie": "one animation: its figure, per-frame update and writer share their state (85 lines)",
    "hopper/archive.py::_read": "one pass over the file's layout, each part checked as it is read (82 lines)",
}
"""'path::qualified name' -> why it is longer than the limit."""


def _own_lines(node: ast.AST, lines: list[str]) -> int:
    """Non-blank lines of node, less those of the functions and classes nested in it."""
    inner: set[int] = set()
    for child in ast.walk(node):
        if child is not node and isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            start = min([child.lineno, *(d.lineno for d in child.decorator_list)])
            inner.update(range(start, child.end_lineno + 1))
    return sum(1 for k in range(node.lineno, node.end_lineno + 1) if k not in inner and lines[k - 1].strip())


def _all_lines(node: ast.AST, lines: list[str]) -> int:
    return sum(1 for k in range(node.lineno, node.end_lineno + 1) if lines[k - 1].strip())


def measure() -> dict[str, tuple[str, int, int]]:
    """'path::qualname' -> (kind, lines, limit) of every class and function."""
    out = {}
    for path in sorted([*ROOT.glob("hopper/**/*.py"), *ROOT.glob("kernels/**/*.py")]):
        text = path.read_text()
        lines = text.splitlines()
        rel = path.relative_to(ROOT).as_posix()

        def visit(node, prefix):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.ClassDef):
                    name = prefix + child.name
                    out[f"{rel}::{name}"] = ("class", _all_lines(child, lines), MAX_CLASS_LINES)
                    visit(child, name + ".")
                elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    name = prefix + child.name
                    out[f"{rel}::{name}"] = ("function", _own_lines(child, lines), MAX_FUNCTION_LINES)
                    visit(child, name + ".")

        visit(ast.parse(text), "")
    return out


def test_no_class_or_function_is_longer_than_its_limit_without_a_reason():
    sizes = measure()
    over = [f"{key}: {kind} of {n} lines (limit {limit})" for key, (kind, n, limit) in sizes.items()
            if n > limit and key not in LONG]  # fmt: skip
    assert not over, "too long, and not in tests/test_layout.py LONG with a reason:\n" + "\n".join(over)


def test_every_listed_exception_still_exists_and_is_still_long():
    sizes = measure()
    stale = [key for key in LONG if key not in sizes or sizes[key][1] <= sizes[key][2]]
    assert not stale, f"LONG lists what is gone or now within its limit: {stale}"


if __name__ == "__main__":
    for key, (kind, n, limit) in sorted(measure().items(), key=lambda kv: -kv[1][1] / kv[1][2])[:40]:
        print(f"{n:5d} / {limit:3d}  {kind:8s} {key}{'  (listed)' if key in LONG else ''}")
