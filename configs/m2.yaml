# M2, motion support only: the nine behaviors snap to blocks and to any surface
# (the table or a block's top face), with no task knowledge.
extends: m1.yaml
mode: m2
behaviors:
  type: snap
  delta1_m: 0.05     # hand-to-object distance that engages Snap to Object
  delta2_m: 0.05     # lifting the controller this far leaves a snap (operator override)
  delta3_m: 0.04     # held-block-to-plane distance that engages Snap to Surface
