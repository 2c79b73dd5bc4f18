"""Session config models (``configs/*.yaml``).

Component sections choose an implementation with ``type:``; the other keys of the
section are that component's params, validated by the component's own model once the
plugin is known (see :func:`subta.config.loader.resolve_components`).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from subta.session.retarget import RetargetParams

__all__ = ["ComponentConfig", "MetricsConfig", "SessionConfig", "MODES"]

MODES = ("m1", "m2", "m3")


class ComponentConfig(BaseModel):
    """``type:`` names a registered component; every other key is one of its params."""

    model_config = ConfigDict(extra="allow")
    type: str = Field(description="Registered component name (see `subta plugins list`).")

    def params(self) -> dict:
        return dict(self.model_extra or {})


class MetricsConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    pos_tol_m: float = Field(0.04, gt=0, description="A block counts as correctly placed within this position error.")
    ori_tol_deg: float = Field(15.0, gt=0, description="... and within this orientation error (box symmetry removed).")


class SessionConfig(BaseModel):
    """One simulated or real session."""

    model_config = ConfigDict(extra="forbid")
    extends: str | list[str] | None = Field(None, description="Config file(s) this one layers on, relative to it.")
    task: str = Field("horse", description="Task name (see `subta tasks list`).")
    mode: Literal["m1", "m2", "m3"] = Field(
        "m1", description="m1 standard teleoperation, m2 motion support only, m3 full SUBTA.")
    seed: int = Field(0, description="Seed of everything random: block layout, subject, noise.")
    rate_hz: float = Field(20.0, gt=0, le=1000, description="Control and recording rate.")
    timeout_s: float = Field(180.0, gt=0, description="The session ends unsuccessfully after this much simulated time.")
    output: str = Field("runs/{task}-{mode}-seed{seed}", description="Output folder; {task}, {mode}, {seed} expand.")
    tasks_dirs: list[str] = Field(default_factory=list, description="Extra folders of task YAML files.")
    realtime: bool = Field(False, description="Pace the loop to the wall clock instead of running flat out.")
    video: bool = Field(False, description="Write session.mp4 from a simulated camera.")
    robot: ComponentConfig = Field(default_factory=lambda: ComponentConfig(type="pybullet"),
                                   description="Robot backend.")
    operator: ComponentConfig = Field(default_factory=lambda: ComponentConfig(type="synthetic"),
                                      description="Who drives: a simulated person, a replay...")
    tracker: ComponentConfig = Field(default_factory=lambda: ComponentConfig(type="groundtruth"),
                                     description="Block tracker.")
    intention: ComponentConfig | None = Field(None, description="Task and intention estimator (m3).")
    planner: ComponentConfig | None = Field(None, description="Task planner (m3).")
    behaviors: ComponentConfig | None = Field(None, description="Motion-support behaviours (m2, m3).")
    observers: list[ComponentConfig] = Field(default_factory=list, description="Extra observers (digital twin...).")
    retarget: RetargetParams = Field(default_factory=RetargetParams, description="Hand to end-effector mapping.")
    metrics: MetricsConfig = Field(default_factory=MetricsConfig, description="Metric tolerances.")
