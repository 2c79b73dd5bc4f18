"""Built-in plugin: the digital twin (rerun)."""

from __future__ import annotations

from subta.plugins import hookimpl


@hookimpl
def subta_register_components(register):
    from subta_twin.rerun_twin import RerunParams, RerunTwin

    register("observer", "rerun", RerunTwin, params=RerunParams,
             description="Digital twin in rerun: blocks, end effectors, target ghost, surfaces, scene graph, "
                         "behavior states, intention and plan; to a .rrd file or a live viewer.")
