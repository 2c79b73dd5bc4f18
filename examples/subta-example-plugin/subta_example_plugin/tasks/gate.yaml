schema_version: 1
name: gate
description: Two blocks on their sides with a lying block across them.
goals:
  - blocks:
      - {id: post_a, orientation: side-lie}
      - {id: post_b, orientation: side-lie, beside: post_a, side: right, front: parallel, gap_m: 0.0, offset_m: 0.0, lateral_m: 0.1}
      - {id: top, orientation: lie, rests_on: [post_a, post_b], front: perpendicular}
