"""Loading configs: ``extends:`` layering, ``--set`` overrides, located errors."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from subta.config.schema import SessionConfig
from subta.errors import Problem, UserError
from subta.yamlio import YamlDoc, load_yaml, pydantic_problems

__all__ = ["load_config", "ResolvedConfig", "parse_set", "default_config_path", "resolve_components"]


def default_config_path() -> Path:
    here = Path(__file__).resolve().parents[2] / "configs" / "default.yaml"
    return here


class _Origins(YamlDoc):
    """Line lookup across layered files: each field path remembers its (file, line)."""

    def __init__(self):
        super().__init__({}, {}, "")
        self.where: dict[tuple, tuple[str, int | None]] = {}

    def locate(self, path: tuple) -> tuple[str | None, int | None]:
        path = tuple(path)
        while path:
            if path in self.where:
                return self.where[path]
            path = path[:-1]
        return self.where.get((), (None, None))


def _merge(base: dict, top: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in top.items():
        both_maps = isinstance(v, dict) and isinstance(out.get(k), dict)
        # A component section with a new `type:` replaces the old one; otherwise mappings merge.
        if both_maps and ("type" not in v or v.get("type") == out[k].get("type")):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _load_layers(path: Path, origins: _Origins, seen: tuple[Path, ...] = ()) -> dict:
    path = path.resolve() if path.exists() else path
    if path in seen:
        raise UserError("config extends itself in a loop: " + " -> ".join(str(p) for p in (*seen, path)))
    doc = load_yaml(path)
    if doc.data is None or doc.data == {}:
        data: dict = {}
    elif not isinstance(doc.data, dict):
        raise UserError("a config file must be a mapping of keys to values", file=str(path), line=1)
    else:
        data = doc.data
    base: dict = {}
    ext = data.get("extends")
    if ext:
        for parent in [ext] if isinstance(ext, str) else ext:
            ppath = (path.parent / str(parent))
            if not ppath.exists():
                raise UserError(f"extends '{parent}': file not found", file=str(path),
                                line=doc.line_of(("extends",)), field="extends")
            base = _merge(base, _load_layers(ppath, origins, (*seen, path)))
    for p, line in doc.lines.items():
        origins.where[p] = (str(path), line)
    merged = _merge(base, {k: v for k, v in data.items() if k != "extends"})
    return merged


def parse_set(expr: str) -> tuple[list[str], Any]:
    if "=" not in expr:
        raise UserError(f"--set expects path.to.key=value, got '{expr}'", field="--set")
    key, value = expr.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise UserError(f"--set: bad key '{key}'", field="--set", hint="e.g. --set robot.max_ee_speed_m_s=0.3")
    try:
        parsed = yaml.safe_load(value) if value.strip() else ""
    except yaml.YAMLError:
        parsed = value
    return key.split("."), parsed


class ResolvedConfig:
    """A validated config plus where each of its fields came from."""

    def __init__(self, config: SessionConfig, origins: _Origins, raw: dict):
        self.config = config
        self.origins = origins
        self.raw = raw

    def problem(self, message: str, path: tuple, hint: str | None = None) -> Problem:
        file, line = self.origins.locate(path)
        return Problem(message, file=file, line=line, field=".".join(str(p) for p in path), hint=hint)


def load_config(path: str | Path | None, sets: list[str] = (), overrides: dict | None = None) -> ResolvedConfig:
    """Load a config file (or the default one), apply ``--set`` and CLI overrides, validate."""
    origins = _Origins()
    path = Path(path) if path else default_config_path()
    data = _load_layers(path, origins)
    for key, value in (overrides or {}).items():
        if value is not None:
            data[key] = value
            origins.where[(key,)] = ("command line", None)
    parsed = [(expr, *parse_set(expr)) for expr in sets]
    made_by_set: set[str] = set()  # top-level sections that only a --set gave the config
    # Component type changes first: a new `type:` replaces the section (as with `extends:`),
    # so `--set tracker.type=aruco` does not inherit the old tracker's params; other
    # --set values then apply on top, in order.
    parsed.sort(key=lambda item: 0 if item[1][-1] == "type" else 1)
    for expr, keys, value in parsed:
        node = data
        for i, k in enumerate(keys[:-1]):
            if not isinstance(node.get(k), dict):
                node[k] = {}
                # a section this --set makes: a field missing from it is the --set's to answer for
                origins.where[tuple(keys[:i + 1])] = (f"--set {expr}", None)
                if i == 0:
                    made_by_set.add(k)
            node = node[k]
        if keys[-1] == "type" and len(keys) >= 2 and node.get("type") not in (None, value):
            node.clear()
        node[keys[-1]] = value
        origins.where[tuple(keys)] = (f"--set {expr}", None)
    try:
        cfg = SessionConfig.model_validate(data)
    except ValidationError as exc:
        problems = pydantic_problems(exc, None)
        for p in problems:
            path_t = tuple(int(s) if s.isdigit() else s for s in (p.field or "").split(".") if s)
            p.file, p.line = origins.locate(path_t)
            if len(path_t) == 2 and path_t[1] == "type" and path_t[0] in made_by_set and p.hint is None:
                section, mode = path_t[0], data.get("mode")
                p.hint = (f"the config has no '{section}' section, so the --set made one without a type; "
                          f"give it one too (--set {section}.type=...)")
                if mode in MODE_USES and section not in MODE_USES[mode]:
                    p.hint += f", though mode {mode} does not run {section}"
        raise UserError(problems) from None
    return ResolvedConfig(cfg, origins, data)


# Which components each mode runs, and which of them it cannot do without.
MODE_USES = {
    "m1": ("robot", "operator", "tracker"),
    "m2": ("robot", "operator", "tracker", "behaviors"),
    "m3": ("robot", "operator", "tracker", "intention", "planner", "behaviors"),
}
MODE_NEEDS = {"m1": (), "m2": ("behaviors",), "m3": ("intention", "planner", "behaviors")}
_EXAMPLE = {"behaviors": "snap", "planner": "ged", "intention": "oracle"}


def resolve_components(rc: ResolvedConfig, manager: Any) -> dict[str, tuple[Any, BaseModel]]:
    """Look up each configured component and validate its params with its own model.

    Returns ``{section: (Component, params_model)}``; observers are keyed ``observers.<i>``.
    """
    cfg = rc.config
    sections: list[tuple[str, str, Any]] = []
    problems: list[Problem] = []
    for kind in MODE_NEEDS[cfg.mode]:
        if getattr(cfg, kind) is None:
            file, line = rc.origins.locate(("mode",))
            article = "an" if kind[0] in "aeiou" else "a"
            problems.append(Problem(f"mode {cfg.mode} needs {article} '{kind}' component", file=file, line=line, field=kind,
                                    hint=f"extend configs/{cfg.mode}.yaml, or add e.g. `{kind}: {{type: "
                                    f"{_EXAMPLE[kind]}}}`"))
    for kind in ("robot", "operator", "tracker", "intention", "planner", "behaviors"):
        comp = getattr(cfg, kind)
        # The mode decides which support runs: M1 none, M2 behaviors, M3 everything.
        if comp is not None and kind in MODE_USES[cfg.mode]:
            sections.append((kind, kind, comp))
    for i, comp in enumerate(cfg.observers):
        sections.append((f"observers.{i}", "observer", comp))
    out = {}
    for key, kind, comp in sections:
        path = tuple(int(s) if s.isdigit() else s for s in key.split("."))
        file, line = rc.origins.locate((*path, "type"))
        try:
            component = manager.component(kind, comp.type, file=file, line=line, field=".".join(map(str, path)) + ".type")
        except UserError as exc:
            problems.extend(exc.problems)
            continue
        try:
            params = component.params.model_validate(comp.params())
        except ValidationError as exc:
            for p in pydantic_problems(exc, None, prefix=path):
                ppath = tuple(int(s) if s.isdigit() else s for s in (p.field or "").split("."))
                p.file, p.line = rc.origins.locate(ppath)
                problems.append(p)
            continue
        out[key] = (component, params)
    if problems:
        raise UserError(problems)
    return out
