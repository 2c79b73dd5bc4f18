"""SUBTA: supported bimanual teleoperation for structured assembly.

The kernel is small and light: importing it loads none of torch, pybullet, open3d,
OpenCV or rerun. Public names are loaded on first use.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

_PUBLIC = {
    "Pose": "subta.geometry",
    "UserError": "subta.errors",
    "load_task": "subta.tasks.library",
    "TaskLibrary": "subta.tasks.library",
    "task_overlap": "subta.tasks.library",
    "scene_graph": "subta.scene.graph",
    "SceneGraphParams": "subta.scene.graph",
    "placement_metrics": "subta.metrics",
    "load_config": "subta.config.loader",
    "run_session": "subta.session.runner",
    "read_log": "subta.session.recorder",
    "hookimpl": "subta.plugins",
}

__all__ = ["__version__", *_PUBLIC]


def __getattr__(name: str) -> Any:
    if name in _PUBLIC:
        return getattr(import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'subta' has no attribute {name!r}")
