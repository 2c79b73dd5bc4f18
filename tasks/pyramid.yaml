schema_version: 1
name: pyramid
description: "Our design: two lying blocks side by side, a crosspiece over both and a standing top."
goals:
  - name: default
    blocks:
      - {id: base_left, orientation: lie}
      - {id: base_right, orientation: lie, beside: base_left, side: right, front: parallel, gap_m: 0.0, offset_m: 0.0, lateral_m: 0.05}
      - {id: cross, orientation: lie, rests_on: [base_left, base_right], front: perpendicular}
      - {id: top, orientation: stand, rests_on: cross, at: center, front: parallel}
notes: The two bases touch along their long faces; the crosspiece spans both.
