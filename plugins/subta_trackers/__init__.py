"""Built-in plugin: block trackers."""

from __future__ import annotations

from subta.plugins import hookimpl


@hookimpl
def subta_register_components(register):
    from subta_trackers.groundtruth import GroundTruthParams, GroundTruthTracker

    register("tracker", "groundtruth", GroundTruthTracker, params=GroundTruthParams,
             description="Simulator block poses with configurable noise, latency and dropout.")
