# M3, full SUBTA: task and intention estimation, the GED task planner and the nine
# motion-support behaviors snapping placements to the planner's target pose.
extends: m2.yaml
mode: m3
intention:
  type: gnn          # the learned estimator (checkpoint plugins/subta_learning/checkpoints/gnn.pt);
                     # `--set intention.type=oracle` is the ground-truth ablation
planner:
  type: ged
behaviors:
  type: snap
  target_snap_m: 0.06    # the held block snaps to the planned target within 6 cm ...
  target_snap_deg: 35    # ... and 35 degrees
