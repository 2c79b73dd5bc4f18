"""Operator ``replay``: plays back the operator stream of a recorded session."""

from __future__ import annotations

import math
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from subta.contracts import HANDS, HandInput, Operator, OperatorOutput, SessionContext, WorldState
from subta.errors import UserError
from subta.geometry import Pose
from subta.session.recorder import pose_columns, read_log


class ReplayParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    recording: str = Field(description="Output folder of the session to replay (holds log/).")


class ReplayOperator(Operator):
    def __init__(self, params: ReplayParams):
        self.params = params
        table = read_log(Path(params.recording))
        cols = set(table.column_names)
        need = [c for h in HANDS for c in (*pose_columns(f"{h}.hand"), f"{h}.grip", f"{h}.label")]
        missing = [c for c in need if c not in cols]
        if missing:
            raise UserError(f"recording lacks operator columns ({', '.join(missing[:3])}...)",
                            file=str(Path(params.recording) / "log"))
        self.rows = table.select(need + ["task_label"]).to_pylist()
        self.i = 0

    def reset(self, ctx: SessionContext, first: WorldState) -> None:
        self.i = 0

    def act(self, world: WorldState) -> OperatorOutput:
        row = self.rows[min(self.i, len(self.rows) - 1)]
        self.i += 1
        hands, labels = {}, {}
        for h in HANDS:
            v = [row[c] for c in pose_columns(f"{h}.hand")]
            if any(math.isnan(x) for x in v):
                raise UserError(f"recording has no {h} hand pose at tick {self.i}",
                                file=str(Path(self.params.recording) / "log"))
            hands[h] = HandInput(Pose(tuple(v[:3]), tuple(v[3:])), float(row[f"{h}.grip"]))
            labels[h] = row[f"{h}.label"]
        return OperatorOutput(hands, labels, row["task_label"] or None, done=self.i >= len(self.rows))
