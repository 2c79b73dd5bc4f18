"""Built-in plugin: the task planner (graph edit distance to the goal scene graph)."""

from __future__ import annotations

from subta.plugins import hookimpl


@hookimpl
def subta_register_components(register):
    from subta_planning.planner import GedPlanner, GedPlannerParams

    register("planner", "ged", GedPlanner, params=GedPlannerParams,
             description="Exact graph edit distance to the goal graph; next block, its target pose, corrections.")
