"""The oracle intention: ground truth where an estimator would guess (for ablations and tests)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from subta.contracts import ACTIONS, HANDS, SessionContext, WorldState

__all__ = ["OracleIntention", "OracleParams"]


class OracleParams(BaseModel):
    model_config = ConfigDict(extra="forbid")


class OracleIntention:
    """Task from the session's task (probability 1 for it and every task it contains),
    actions from the operator's ground-truth labels. Every output has ``source: oracle``."""

    def __init__(self, params: OracleParams | None = None):
        self.params = params or OracleParams()
        self._task: dict[str, float] = {}

    def reset(self, ctx: SessionContext) -> None:
        """Task probabilities over the study tasks (at most five blocks) and the session's task."""
        from subta.tasks.library import TaskLibrary, task_overlap
        from subta_learning.dataset import MAX_BLOCKS

        name = ctx.task.name
        try:
            lib = TaskLibrary(dirs=list(getattr(ctx.config, "tasks_dirs", None) or []))
            tasks = [t for t in lib.all() if t.n_blocks <= MAX_BLOCKS and t.name != name]
            labels = set(task_overlap([ctx.task, *tasks])[name])
            names = {t.name for t in tasks} | {name}
        except Exception:  # noqa: BLE001 - a broken extra task file must not stop the oracle
            labels, names = {name}, {name}
        self._task = {t: (1.0 if t in labels else 0.0) for t in sorted(names)}

    def estimate(self, world: WorldState) -> dict:
        labels = world.operator.labels if world.operator is not None else {}
        out: dict = {"source": "oracle", "task": dict(self._task)}
        for h in HANDS:
            action = labels.get(h) or "idle"
            probs = [1.0 if a == action else 0.0 for a in ACTIONS]
            out[h] = {"action": action, "probs": probs, "source": "oracle"}
        return out
