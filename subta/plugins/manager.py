"""The plugin manager: discovery, the component registry, and failure reporting."""

from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import pluggy
from pydantic import BaseModel

from subta.errors import UserError
from subta.plugins import COMPONENT_KINDS, PROJECT, hookspecs

__all__ = ["Component", "PluginInfo", "PluginFailure", "PluginManager", "get_manager", "AUTOLOAD_ENV", "TRACE_ENV"]

AUTOLOAD_ENV = "SUBTA_DISABLE_PLUGIN_AUTOLOAD"  # set to 1: load no entry points (only explicit plugins)
TRACE_ENV = "SUBTA_TRACE_HOOKS"  # set to 1: print every hook call to stderr


class _NoParams(BaseModel):
    model_config = {"extra": "forbid"}


@dataclass
class Component:
    kind: str
    name: str
    factory: Any
    params: type[BaseModel]
    description: str
    plugin: str

    def build(self, params: dict | BaseModel | None = None) -> Any:
        model = params if isinstance(params, BaseModel) else self.params.model_validate(params or {})
        return self.factory(model)


@dataclass
class PluginInfo:
    name: str
    distribution: str
    module: str
    hooks: list[str] = field(default_factory=list)
    components: list[str] = field(default_factory=list)


@dataclass
class PluginFailure:
    name: str
    distribution: str
    reason: str


class PluginManager:
    def __init__(self, autoload: bool | None = None, extra: list[Any] = ()):
        self.pm = pluggy.PluginManager(PROJECT)
        self.pm.add_hookspecs(hookspecs)
        self.components: dict[str, dict[str, Component]] = {k: {} for k in COMPONENT_KINDS}
        self.plugins: list[PluginInfo] = []
        self.failures: list[PluginFailure] = []
        if os.environ.get(TRACE_ENV):
            self.pm.trace.root.setwriter(lambda s: sys.stderr.write(s))
            self.pm.enable_tracing()
        if autoload is None:
            autoload = not os.environ.get(AUTOLOAD_ENV)
        if autoload:
            self._load_entry_points()
        for obj in extra:
            self.add(obj, name=getattr(obj, "__name__", repr(obj)), distribution="(in-process)")

    def _load_entry_points(self) -> None:
        seen = set()
        for ep in sorted(metadata.entry_points(group=PROJECT), key=lambda e: e.name):
            if ep.name in seen:
                continue
            seen.add(ep.name)
            dist = f"{ep.dist.name} {ep.dist.version}" if ep.dist else "?"
            try:
                obj = ep.load()
            except Exception as exc:  # noqa: BLE001 - a broken plugin must not take the others down
                self.failures.append(PluginFailure(ep.name, dist, f"import failed: {type(exc).__name__}: {exc}"))
                continue
            self.add(obj, name=ep.name, distribution=dist)

    def add(self, obj: Any, name: str, distribution: str) -> None:
        """Register one plugin module or object; failures are recorded, not raised."""
        if isinstance(obj, str):
            obj = importlib.import_module(obj)
        try:
            self.pm.register(obj, name=name)
            self.pm.check_pending()
        except pluggy.PluginValidationError as exc:
            if self.pm.is_registered(obj):
                self.pm.unregister(obj)
            self.failures.append(PluginFailure(name, distribution, f"invalid hook: {exc}"))
            return
        info = PluginInfo(name, distribution, getattr(obj, "__name__", type(obj).__name__))
        info.hooks = sorted(h.name for h in (self.pm.get_hookcallers(obj) or []))
        registered: list[Component] = []

        def register(kind: str, name: str, factory: Any, params: type[BaseModel] | None = None,
                     description: str = "") -> None:
            if kind not in self.components:
                raise ValueError(f"unknown component kind '{kind}' (kinds: {', '.join(COMPONENT_KINDS)})")
            registered.append(Component(kind, name, factory, params or _NoParams, description, info.name))

        impl = getattr(obj, "subta_register_components", None)
        if impl is not None:
            try:
                impl(register=register)
            except Exception as exc:  # noqa: BLE001
                self.pm.unregister(obj)
                self.failures.append(PluginFailure(name, distribution, f"registration failed: {type(exc).__name__}: {exc}"))
                return
        for comp in registered:
            self.components[comp.kind][comp.name] = comp
            info.components.append(f"{comp.kind}:{comp.name}")
        self.plugins.append(info)

    @property
    def hook(self) -> Any:
        return self.pm.hook

    def component(self, kind: str, name: str, *, file: str | None = None, line: int | None = None,
                  field: str | None = None) -> Component:
        available = self.components.get(kind, {})
        if name not in available:
            names = ", ".join(sorted(available)) or "none installed"
            hint = None
            if self.failures:
                hint = "some plugins failed to load: " + "; ".join(f"{f.name} ({f.reason})" for f in self.failures)
            raise UserError(f"unknown {kind} '{name}' (available: {names})", file=file, line=line,
                            field=field, hint=hint)
        return available[name]

    def task_dirs(self) -> list:
        out = []
        for dirs in self.pm.hook.subta_task_dirs():
            out.extend(dirs or [])
        return out


_MANAGER: PluginManager | None = None


def get_manager() -> PluginManager:
    global _MANAGER
    if _MANAGER is None:
        _MANAGER = PluginManager()
    return _MANAGER
