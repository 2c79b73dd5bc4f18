"""M1 retargeting: a hand pose maps to an end-effector target by offset and scale.

``ee_position = origin_m + scale * hand_position`` and
``ee_orientation = hand_orientation * tool_quat``. The controller frame is the VR
tracking frame (z up, operator at -y); ``tool_quat`` turns an upright controller into a
top-down gripper, so a hand held naturally points the fingers at the table.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from subta.geometry import Pose, quat_conjugate, quat_multiply

__all__ = ["RetargetParams", "Retarget"]


class RetargetParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    origin_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="World point that the controller-frame origin maps to.")
    scale: float = Field(1.0, gt=0, description="Motion scaling from hand to end effector.")
    tool_quat: tuple[float, float, float, float] = Field(
        (1.0, 0.0, 0.0, 0.0),
        description="Rotation from controller to gripper frame (x y z w); default: 180 deg about x, "
        "so the gripper's approach axis points down when the controller is held level.")


class Retarget:
    def __init__(self, params: RetargetParams | None = None):
        self.params = params or RetargetParams()
        self._origin = np.asarray(self.params.origin_m, dtype=float)
        self._tool = np.asarray(self.params.tool_quat, dtype=float)

    def hand_to_ee(self, hand: Pose) -> Pose:
        p = self._origin + self.params.scale * hand.p
        q = quat_multiply(hand.q, self._tool)
        return Pose(tuple(float(v) for v in p), tuple(float(v) for v in q))  # type: ignore[arg-type]

    def ee_to_hand(self, ee: Pose) -> Pose:
        """Inverse map: the hand pose a person would hold to put the gripper at ``ee``."""
        p = (ee.p - self._origin) / self.params.scale
        q = quat_multiply(ee.q, quat_conjugate(self._tool))
        return Pose(tuple(float(v) for v in p), tuple(float(v) for v in q))  # type: ignore[arg-type]
