"""Params of the learned intention plugin (pydantic only: no torch at import)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["DEFAULT_CHECKPOINT", "GnnIntentionParams"]

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "gnn.pt"


class GnnIntentionParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    checkpoint: str = Field("builtin",
                            description="Weights (.pt state_dict) with its model card (.json) next to it; "
                            "'builtin' is the committed plugins/subta_learning/checkpoints/gnn.pt.")
    every_ticks: int = Field(1, ge=1, description="Run the model every this many ticks; reuse the last output between.")
    threads: int = Field(1, ge=1, description="torch CPU threads for inference.")
    jit: bool = Field(True, description="Trace and freeze the model (TorchScript) for the session's block count: "
                                         "about half the latency of eager mode at batch 1.")
