"""The learned intention plugin: a checkpointed model over a sliding 3 s window (torch)."""

from __future__ import annotations

from collections import deque

import numpy as np

from subta.contracts import HANDS, SessionContext, WorldState
from subta.errors import UserError
from subta_learning.plugin_params import DEFAULT_CHECKPOINT, GnnIntentionParams

__all__ = ["GnnIntention"]


class GnnIntention:
    """Keeps the last ``window`` ticks (3 s at 20 Hz) of the operator's hand poses and the
    tracked block poses and runs the checkpointed model on them each tick.

    Output: ``{"source": "gnn", "task": {name: prob}, "left": {"action", "probs"}, "right": ...}``.
    Until the window is full the oldest tick is repeated (as if the operator had stood still).
    """

    def __init__(self, params: GnnIntentionParams | None = None):
        from pathlib import Path

        import torch

        from subta_learning.train import load_checkpoint

        self.params = params or GnnIntentionParams()
        path = DEFAULT_CHECKPOINT if self.params.checkpoint == "builtin" else Path(self.params.checkpoint)
        if not path.exists():
            how = ("`subta dataset generate --output runs/intention-data` then "
                   f"`subta intention train --data runs/intention-data --output {path}`")
            default = path.resolve() == DEFAULT_CHECKPOINT.resolve()
            raise UserError("intention checkpoint not found" + (" (the default one is not built yet)" if default else ""),
                            file=str(path), field="intention.checkpoint", hint=f"make it with {how}")
        self._torch = torch
        torch.set_num_threads(self.params.threads)
        self.model, self.card = load_checkpoint(path)
        self.task_names = list(self.card.get("task_names") or [f"task{i}" for i in range(self.model.n_tasks)])
        self.action_names = list(self.card.get("action_names") or [])
        self.window = int(self.model.window)
        self.max_blocks = int(self.model.max_blocks)
        self.reset(None)

    def reset(self, ctx: SessionContext | None) -> None:
        self._hands: deque = deque(maxlen=self.window)
        self._blocks: deque = deque(maxlen=self.window)
        self._names: list[str] | None = None
        self._last_blocks: np.ndarray | None = None
        self._last: dict | None = None
        self._n = 0
        self._fn = None  # traced model for this session's block count

    def _runner(self, example: tuple):
        if self._fn is None:
            self._fn = self.model
            if self.params.jit:
                import warnings

                torch = self._torch
                try:
                    with warnings.catch_warnings(), torch.no_grad():
                        warnings.simplefilter("ignore")
                        self._fn = torch.jit.freeze(torch.jit.trace(self.model, example, strict=False))
                except Exception:  # noqa: BLE001 - eager mode is always correct, only slower
                    self._fn = self.model
        return self._fn

    def _frame(self, world: WorldState) -> None:
        op = world.operator
        if op is None:
            hands = self._hands[-1] if self._hands else np.zeros((2, 7), np.float32)
        else:
            hands = np.array([op.hands[h].pose.as_list() for h in HANDS], dtype=np.float32)
        if self._names is None:
            names = sorted(world.blocks, key=lambda s: (len(s), s))
            if len(names) > self.max_blocks:
                raise UserError(f"the task has {len(names)} blocks; this model handles at most {self.max_blocks}",
                                field="intention.checkpoint")
            self._names = names
        blocks = np.zeros((len(self._names), 7), np.float32) if self._last_blocks is None else self._last_blocks.copy()
        for i, n in enumerate(self._names):
            tb = world.blocks.get(n)
            if tb is not None:
                v = np.asarray(tb.pose.as_list(), dtype=np.float32)
                if np.isfinite(v).all():
                    blocks[i] = v
        self._last_blocks = blocks
        self._hands.append(hands)
        self._blocks.append(blocks)

    def estimate(self, world: WorldState) -> dict:
        self._frame(world)
        self._n += 1
        if self._last is not None and (self._n - 1) % self.params.every_ticks:
            return self._last
        torch = self._torch
        pad = self.window - len(self._hands)
        hands = np.stack([self._hands[0]] * pad + list(self._hands))[None]
        blocks = np.stack([self._blocks[0]] * pad + list(self._blocks))[None]
        mask = np.ones((1, blocks.shape[2]), dtype=bool)
        with torch.inference_mode():
            x = (torch.from_numpy(hands), torch.from_numpy(blocks), torch.from_numpy(mask))
            out = self._runner(x)(*x)
            task = torch.sigmoid(out["task"])[0].tolist()
            res: dict = {"source": "gnn", "task": dict(zip(self.task_names, (round(p, 4) for p in task), strict=False))}
            for h in HANDS:
                p = torch.softmax(out[h], -1)[0].tolist()
                k = int(np.argmax(p))
                res[h] = {"action": self.action_names[k] if k < len(self.action_names) else str(k),
                          "probs": [round(x, 4) for x in p]}
        self._last = res
        return res
