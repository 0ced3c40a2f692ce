"""Size limits that keep the code readable: no function over 80 lines, no class over 300, no module over 500, in
slamkit/ and plugins/ (docstrings and comments count: they are read too)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIMITS = {"function": 80, "class": 300, "module": 500}


def _sizes() -> list[tuple[str, str, int]]:
    out = []
    for package in ("slamkit", "plugins"):
        for path in sorted((ROOT / package).rglob("*.py")):
            text = path.read_text()
            name = str(path.relative_to(ROOT))
            out.append(("module", name, len(text.splitlines())))
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    kind = "class" if isinstance(node, ast.ClassDef) else "function"
                    assert node.end_lineno is not None
                    out.append((kind, f"{name}:{node.lineno} {node.name}", node.end_lineno - node.lineno + 1))
    return out


@pytest.mark.parametrize("kind", list(LIMITS))
def test_no_unit_is_over_its_limit(kind):
    sizes = [(name, n) for k, name, n in _sizes() if k == kind]
    assert sizes, kind
    over = [f"{name}: {n} lines" for name, n in sizes if n > LIMITS[kind]]
    assert not over, f"over {LIMITS[kind]} lines: {over}"
