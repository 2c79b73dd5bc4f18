"""YAML reading that remembers where every value came from.

Validation messages must name the file and the line of the offending field, so the
loader keeps a map from field path (a tuple of keys and indices) to line number.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from subta.errors import Problem, UserError

__all__ = ["load_yaml", "YamlDoc", "pydantic_problems"]


class YamlDoc:
    """Parsed YAML data plus the line of each field path."""

    def __init__(self, data: Any, lines: dict[tuple, int], file: str):
        self.data = data
        self.lines = lines
        self.file = file

    def line_of(self, path: tuple) -> int | None:
        """Line of ``path``, or of its nearest ancestor that has one."""
        path = tuple(path)
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        return self.lines.get((), None)


def _walk(node: yaml.Node, path: tuple, lines: dict[tuple, int]) -> Any:
    lines[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        out: dict[Any, Any] = {}
        for key_node, value_node in node.value:
            key = _scalar(key_node)
            if key in out:
                raise UserError(f"duplicate key '{key}'", line=key_node.start_mark.line + 1,
                                field=".".join(str(p) for p in (*path, key)))
            lines[(*path, key)] = key_node.start_mark.line + 1
            out[key] = _walk(value_node, (*path, key), lines)
            lines[(*path, key)] = key_node.start_mark.line + 1
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_walk(item, (*path, i), lines) for i, item in enumerate(node.value)]
    return _scalar(node)


def _scalar(node: yaml.Node) -> Any:
    # Round-trip one node through the safe loader so tags (ints, floats, bools) resolve
    # exactly as yaml.safe_load would resolve them.
    return yaml.safe_load(yaml.serialize(node))


def load_yaml(path: str | Path, text: str | None = None) -> YamlDoc:
    """Parse a YAML file; syntax errors become a :class:`UserError` with the line."""
    path = Path(path)
    try:
        if text is None:
            text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError("file not found", file=str(path)) from None
    except OSError as exc:
        raise UserError(f"cannot read file: {exc.strerror}", file=str(path)) from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        raise UserError(
            f"YAML syntax error: {exc.problem}" + (f" ({exc.context})" if exc.context else ""),
            file=str(path), line=(mark.line + 1) if mark else None,
            hint="check indentation and that every 'key: value' has a space after the colon",
        ) from None
    lines: dict[tuple, int] = {}
    try:
        data = {} if node is None else _walk(node, (), lines)
    except UserError as exc:
        for p in exc.problems:
            p.file = str(path)
        raise
    return YamlDoc(data, lines, str(path))


def pydantic_problems(exc: Any, doc: YamlDoc | None, prefix: tuple = ()) -> list[Problem]:
    """Turn a pydantic ``ValidationError`` into problems located in ``doc``."""
    problems = []
    for err in exc.errors():
        loc = tuple(prefix) + tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        field = ".".join(str(p) for p in loc) or None
        msg = err["msg"]
        hint = None
        if err["type"] == "extra_forbidden":
            msg = "unknown field"
            hint = "remove it or check its spelling against `subta config schema`"
        elif err["type"] == "missing":
            msg = "required field is missing"
        elif "input" in err and err["type"] not in ("value_error",) and not isinstance(err["input"], dict):
            msg = f"{msg} (got {err['input']!r})"
        problems.append(Problem(msg, file=doc.file if doc else None,
                                line=doc.line_of(loc) if doc else None, field=field, hint=hint))
    return problems
