"""Plugin system: pluggy markers, hook specifications and the plugin manager.

A plugin is any module with ``@hookimpl`` functions, made known through the
``subta`` entry-point group (built-ins use the same group as third-party plugins).
"""

from __future__ import annotations

import pluggy

PROJECT = "subta"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

__all__ = ["hookimpl", "hookspec", "PROJECT", "COMPONENT_KINDS"]

COMPONENT_KINDS = ("operator", "tracker", "intention", "planner", "behaviors", "robot", "observer")
