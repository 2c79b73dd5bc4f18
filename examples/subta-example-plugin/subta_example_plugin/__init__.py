"""A minimal third-party SUBTA plugin.

It registers one component (tracker ``frozen``: reports the first poses it ever saw,
like a camera that stopped updating) and ships one task (``gate``).
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from subta.contracts import TrackedBlock, Tracker
from subta.plugins import hookimpl


class FrozenParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    confidence: float = Field(0.5, ge=0, le=1, description="Confidence reported with every pose.")


class FrozenTracker(Tracker):
    def __init__(self, params: FrozenParams):
        self.params = params
        self.first = None

    def reset(self, ctx):
        self.first = None

    def update(self, world):
        if self.first is None and world.robot is not None:
            self.first = dict(world.robot.blocks)
        return {n: TrackedBlock(p, self.params.confidence, stale=True) for n, p in (self.first or {}).items()}


@hookimpl
def subta_register_components(register):
    register("tracker", "frozen", FrozenTracker, params=FrozenParams,
             description="Reports the first block poses forever (an example plugin).")


@hookimpl
def subta_task_dirs():
    return [Path(__file__).parent / "tasks"]
