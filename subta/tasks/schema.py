"""The task file format: pydantic models for ``tasks/*.yaml``.

A task is a block profile plus one or more goal variants. A goal lists its blocks in
build order; each block is placed by *one* relation (the paper's Table I attributes)
or by a pose relative to the anchor (the first block, which stands on the table).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = [
    "BlockProfile",
    "GoalBlock",
    "Goal",
    "TaskSpec",
    "AnchorPose",
    "SCHEMA_VERSION",
    "ORIENTATIONS",
    "FRONTS",
    "PARENT_POSITIONS",
    "NEIGHBOR_SIDES",
]

SCHEMA_VERSION = 1

# Table I labels. Index 0 is "--" (not applicable) in every column.
ORIENTATIONS = ("stand", "lie", "side-lie")  # label 1, 2, 3: orientation w.r.t. parent
FRONTS = ("parallel", "perpendicular")  # label 1, 2: orientation w.r.t. front
PARENT_POSITIONS = ("center", "left", "right")  # label 1, 2, 3: position w.r.t. parent
NEIGHBOR_SIDES = ("left", "right")  # label 1, 2: position w.r.t. neighbour

Orientation = Literal["stand", "lie", "side-lie"]
Front = Literal["parallel", "perpendicular"]
ParentPosition = Literal["center", "left", "right"]
Side = Literal["left", "right"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class BlockProfile(_Strict):
    """The physical block every task block is an instance of (blocks are identical)."""

    size_m: tuple[float, float, float] = Field(
        (0.15, 0.05, 0.03),
        description="Length, width, height in metres, strictly decreasing. The block frame's "
        "x axis runs along the length, y along the width, z along the height.",
    )
    mass_kg: float = Field(0.12, gt=0, description="Mass of one block.")
    friction: float = Field(0.6, ge=0, description="Coulomb friction coefficient of the block surface.")
    color_rgba: tuple[float, float, float, float] = Field(
        (0.80, 0.62, 0.40, 1.0), description="Display colour (light wood by default)."
    )

    @field_validator("size_m")
    @classmethod
    def _distinct(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(v) <= 0:
            raise ValueError("every dimension must be positive")
        if not (v[0] > v[1] > v[2]):
            raise ValueError(
                "the three dimensions must be distinct and given as [length, width, height], "
                "longest first (e.g. [0.15, 0.05, 0.03])"
            )
        return v


class AnchorPose(_Strict):
    """A block pose in the anchor block's frame (origin at the anchor's centre)."""

    xyz_m: tuple[float, float, float] = Field(description="Position in the anchor frame, metres.")
    rpy_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="Roll, pitch, yaw in degrees, relative to the anchor's orientation."
    )


class GoalBlock(_Strict):
    """One block of a goal, placed by a relation to an earlier block or by an anchor-relative pose."""

    id: str = Field(description="Name of this block within the goal, e.g. 'leg_left'.")
    orientation: Orientation | None = Field(
        None,
        description="Table I 'orientation w.r.t. parent': stand (long axis vertical), lie (flat on "
        "its largest face), side-lie (on its long narrow face). Required unless 'pose' is given.",
    )
    # Not called "on": YAML 1.1 reads a bare `on:` key as the boolean true.
    rests_on: str | list[str] | None = Field(
        None, description="Block(s) this one rests on (its parents). Several parents: it is centred over them."
    )
    at: ParentPosition | list[ParentPosition] | None = Field(
        None,
        description="Table I 'position w.r.t. parent' along the parent's long horizontal axis "
        "(left is its -axis side). One per parent; with one parent it defaults to center.",
    )
    beside: str | None = Field(None, description="Block this one stands next to, at the same height.")
    side: Side | None = Field(None, description="Table I 'position w.r.t. neighbour' (with 'beside').")
    front: Front | None = Field(
        None,
        description="Table I 'orientation w.r.t. front': this block's long horizontal axis is parallel "
        "or perpendicular to that of the block it relates to (first parent, or neighbour).",
    )
    gap_m: float = Field(0.0, ge=0, description="With 'beside': free space between the two blocks.")
    offset_m: float | None = Field(
        None, description="Shift along the related block's long horizontal axis; overrides the flush default."
    )
    lateral_m: float = Field(0.0, description="Shift across the related block's long horizontal axis.")
    pose: AnchorPose | None = Field(None, description="Place this block by a pose relative to the anchor.")

    @model_validator(mode="after")
    def _one_placement(self) -> GoalBlock:
        ways = [w for w in ("rests_on", "beside", "pose") if getattr(self, w) is not None]
        if len(ways) > 1:
            raise ValueError(f"give only one of 'rests_on', 'beside', 'pose' (got {', '.join(ways)})")
        if self.pose is None and self.orientation is None:
            raise ValueError("'orientation' is required unless the block is placed by 'pose'")
        if self.beside is not None and self.side is None:
            raise ValueError("'beside' needs 'side: left' or 'side: right'")
        if self.beside is None and self.side is not None:
            raise ValueError("'side' only applies together with 'beside'")
        if self.rests_on is None and self.at is not None:
            raise ValueError("'at' only applies together with 'rests_on'")
        return self

    @property
    def parents(self) -> list[str]:
        if self.rests_on is None:
            return []
        return [self.rests_on] if isinstance(self.rests_on, str) else list(self.rests_on)


class Goal(_Strict):
    """One goal variant: a target assembly written block by block in build order."""

    name: str = Field("default", description="Variant name, unique within the task.")
    blocks: list[GoalBlock] = Field(description="Blocks in build order; the first is the anchor on the table.")


class TaskSpec(_Strict):
    """A task file (``tasks/NAME.yaml``)."""

    schema_version: Literal[1] = Field(description="Task file format version. Currently 1.")
    name: str = Field(description="Task name used on the command line and in configs.",
                      pattern=r"^[a-z0-9][a-z0-9_-]*$")
    description: str = Field("", description="One or two sentences on what is built.")
    block: BlockProfile = Field(default_factory=BlockProfile, description="The block profile.")
    goals: list[Goal] = Field(description="One or more goal variants.")
    notes: str = Field("", description="Free text: design choices, where the paper is silent.")
