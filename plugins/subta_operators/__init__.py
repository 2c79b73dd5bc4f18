"""Built-in plugin: operators (the simulated person, replay of a recording)."""

from __future__ import annotations

from subta.plugins import hookimpl


@hookimpl
def subta_register_components(register):
    from subta_operators.replay import ReplayOperator, ReplayParams

    register("operator", "replay", ReplayOperator, params=ReplayParams,
             description="Replays the operator stream (hand poses, grips, labels) of a recorded session.")
    from subta_operators.synthetic import SyntheticOperator, SyntheticParams

    register("operator", "synthetic", SyntheticOperator, params=SyntheticParams,
             description="Simulated person: per-subject speed, tremor, precision, depth bias; "
                         "minimum-jerk bimanual pick and place.")
