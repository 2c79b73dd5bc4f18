"""The contracts between the session loop and its components.

The kernel owns the loop, the clock and the order; each component is a small class
with the methods below and a pydantic ``Params`` model for its config. Only numpy and
the standard library are used here, so backends for real hardware can implement these
without pulling in the simulator.

Hands are named ``"left"`` and ``"right"`` everywhere. Poses follow
:mod:`subta.geometry` (world frame, z up, quaternions x y z w).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

from subta.geometry import Pose

__all__ = [
    "HANDS",
    "ACTIONS",
    "HandInput",
    "OperatorOutput",
    "RobotObservation",
    "RobotCommand",
    "TrackedBlock",
    "WorldState",
    "Robot",
    "Operator",
    "Tracker",
    "Observer",
    "DeviceNotConnectedError",
    "SessionContext",
]

HANDS = ("left", "right")

# The paper's nine per-hand actions (Experiments section), in label-index order.
ACTIONS = (
    "idle",
    "pick-up",
    "withdraw",
    "stand",
    "lie",
    "side-lie",
    "stand-on-block",
    "lie-on-block",
    "side-lie-on-block",
)


class DeviceNotConnectedError(RuntimeError):
    """A robot or camera method was called before ``connect()`` or after ``close()``."""


@dataclass
class HandInput:
    """What one VR controller gives per tick: its pose and how far the grip is pressed."""

    pose: Pose
    grip: float  # 0 = open, 1 = fully pressed


@dataclass
class OperatorOutput:
    """One tick of operator input, plus the ground truth a simulated operator knows."""

    hands: dict[str, HandInput]
    labels: dict[str, str] = field(default_factory=dict)  # hand -> one of ACTIONS
    task_label: str | None = None
    done: bool = False  # the operator considers the task finished (or gives up)


@dataclass
class RobotCommand:
    """End-effector targets and gripper commands for both arms."""

    ee_target: dict[str, Pose]
    gripper_closed: dict[str, bool]
    # hand -> EE poses that serve as well as ee_target[hand] (the block in the gripper looks the
    # same there: a box is symmetric). A backend may drive to one of them instead when it
    # reaches that one more easily, and says which in its next observation's ee_choice.
    ee_equivalents: dict[str, list[Pose]] = field(default_factory=dict)
    # hand -> how far (m, both fingers together) an open gripper opens, where less than the
    # backend's full opening is wanted (a narrow release beside other blocks). No entry: fully.
    gripper_open_width_m: dict[str, float] = field(default_factory=dict)


@dataclass
class RobotObservation:
    """What a robot backend reports each tick."""

    ee: dict[str, Pose]
    gripper_width_m: dict[str, float]
    joints: dict[str, list[float]]
    grasped: dict[str, str | None]  # hand -> block name held by real finger contact, if any
    blocks: dict[str, Pose] = field(default_factory=dict)  # simulator ground truth; {} on hardware
    # hand -> which pose the last command was driven to, where it offered ee_equivalents: 0 its
    # ee_target, k its k-th equivalent. No entry where it offered none (or the backend ignores them).
    ee_choice: dict[str, int] = field(default_factory=dict)


@dataclass
class TrackedBlock:
    pose: Pose
    confidence: float = 1.0
    stale: bool = False
    # Session time (s) at which the pose was measured, when the tracker knows it (its latency);
    # None: this tick's. Consumers that pair a pose with the robot's state at that time use it.
    t_s: float | None = None


@dataclass
class WorldState:
    """Everything one tick knows, passed to components in loop order."""

    tick: int
    t_s: float
    operator: OperatorOutput | None = None
    command: RobotCommand | None = None
    robot: RobotObservation | None = None
    blocks: dict[str, TrackedBlock] = field(default_factory=dict)
    intention: Any = None
    plan: Any = None
    behaviors: dict[str, Any] = field(default_factory=dict)


@dataclass
class SessionContext:
    """Fixed facts of a session every component may read at reset."""

    task: Any  # subta.tasks.library.Task
    mode: str
    seed: int
    rate_hz: float
    retarget: Any  # subta.session.retarget.Retarget
    output_dir: Any = None
    config: Any = None
    robot: Any = None  # the connected Robot, for simulated sensors that render its scene


class Robot(abc.ABC):
    """A bimanual robot: simulated or real. ``step`` advances one control period."""

    @abc.abstractmethod
    def connect(self, ctx: SessionContext) -> RobotObservation:
        """Start the backend, place the task's blocks, return the first observation."""

    @abc.abstractmethod
    def observe(self) -> RobotObservation: ...

    @abc.abstractmethod
    def command(self, cmd: RobotCommand) -> None:
        """Apply targets; safety limits (joint, speed, workspace) are enforced here."""

    @abc.abstractmethod
    def step(self, dt_s: float) -> None:
        """Advance the world by one control period (physics sub-steps for a simulator)."""

    @abc.abstractmethod
    def close(self) -> None: ...

    def render(self, width: int = 640, height: int = 480) -> Any:  # noqa: ARG002
        """An RGB image of the scene (for --video), or None when the backend has no camera."""
        return None


class Operator(abc.ABC):
    """Whoever drives the session: a simulated person, a replay, a real VR rig."""

    @abc.abstractmethod
    def reset(self, ctx: SessionContext, first: WorldState) -> None: ...

    @abc.abstractmethod
    def act(self, world: WorldState) -> OperatorOutput:
        """Input for this tick, given what the operator can see (tracked blocks, robot)."""


class Tracker(abc.ABC):
    """Estimates block poses from the robot's sensors (or the simulator's ground truth)."""

    @abc.abstractmethod
    def reset(self, ctx: SessionContext) -> None: ...

    @abc.abstractmethod
    def update(self, world: WorldState) -> dict[str, TrackedBlock]: ...


class Observer:
    """Receives the lifecycle of a session. Override what you need."""

    def on_start(self, ctx: SessionContext, world: WorldState) -> None: ...

    def on_tick(self, world: WorldState) -> None: ...

    def on_event(self, world: WorldState, event: dict) -> None: ...

    def on_end(self, world: WorldState, summary: dict) -> None: ...
