"""Hook specifications: every hook a SUBTA plugin may implement.

All hooks are prefixed ``subta_``. A misspelled hook name in a plugin is an error
(the manager calls ``check_pending``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from subta.plugins import hookspec

# --- registration -------------------------------------------------------------------


@hookspec
def subta_register_components(register: Callable[..., None]) -> None:
    """Register swappable components.

    Call ``register(kind, name, factory, params=Model, description="...")`` once per
    component. ``kind`` is one of ``operator, tracker, intention, planner, behaviors,
    robot, observer``; ``factory(params)`` builds the component from its validated
    pydantic ``params`` model. Returns nothing; every plugin is called.
    """


@hookspec
def subta_task_dirs() -> list[Path] | None:
    """Folders of task YAML files this plugin ships. Every plugin is called; results are merged."""


# --- session lifecycle (broadcast to every plugin) ----------------------------------


@hookspec
def subta_session_start(ctx: Any, world: Any) -> None:
    """A session is about to run its first tick. ``ctx`` is a ``SessionContext``."""


@hookspec
def subta_session_tick(world: Any) -> None:
    """One tick finished; ``world`` is that tick's ``WorldState``. Keep it fast."""


@hookspec
def subta_session_event(world: Any, event: dict) -> None:
    """Something happened (grasp, drop, behavior transition...). ``event`` has a ``type`` key."""


@hookspec
def subta_session_end(world: Any, summary: dict) -> None:
    """The session ended; ``summary`` holds the metrics and the end reason."""
