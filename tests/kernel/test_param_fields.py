"""Parameter models declare each field once.

A pydantic model keeps the last of two fields with one name, silently: a second
``block_clearance_m`` in the robot's params (session 6) replaced the layout's start gap,
and ``--set robot.block_clearance_m=...`` changed both. This reads every model's source.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _duplicates(path: Path, root: Path = ROOT) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.ClassDef):
            continue
        seen: dict[str, int] = {}
        for stmt in node.body:
            if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
                name = stmt.target.id
                if name in seen:
                    found.append(f"{path.relative_to(root)}:{stmt.lineno}: {node.name}.{name} "
                                 f"(first at line {seen[name]})")
                seen.setdefault(name, stmt.lineno)
    return found


def test_no_class_declares_a_field_twice():
    files = sorted((ROOT / "subta").rglob("*.py")) + sorted((ROOT / "plugins").rglob("*.py"))
    assert len(files) > 20
    assert [d for f in files for d in _duplicates(f)] == []


def test_the_check_sees_a_duplicate(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("class P:\n    a: int = 1\n    b: int = 2\n    a: float = 0.0\n", encoding="utf-8")
    assert _duplicates(src, tmp_path) == ["m.py:4: P.a (first at line 2)"]
