# M3 on the planner benchmark tasks (wall-12, stack-20): what differs from m3.yaml is what
# 12 and 20 blocks need. The learned intention model handles up to 5 blocks, so the task
# comes from the config (the `oracle` plugin, labelled so in every output); the pick-up
# band is wider (the default one holds 5 blocks; these bands hold 20, docs/robot.md). The
# planner's search budget for large goals is its default (planner.large_task_max_expansions).
#   subta run configs/m3-large.yaml --task stack-20
extends: m3.yaml
task: wall-12
intention:
  type: oracle
robot:
  block_x_range_m: [-0.55, 0.55]
  block_y_range_m: [0.2, 0.7]
