"""Built-in plugin: motion support (the nine behaviors of the paper's Table II)."""

from __future__ import annotations

from subta.plugins import hookimpl


@hookimpl
def subta_register_components(register):
    from subta_support.behaviors import SnapBehaviors, SnapParams

    register("behaviors", "snap", SnapBehaviors, params=SnapParams,
             description="Nine gated behaviors per hand (snap, align, grasp, release...); M2 surfaces, M3 targets.")
