schema_version: 1
name: frame
description: Four lying blocks closing a square frame, corner to corner.
goals:
  - name: default
    blocks:
      - {id: bottom, orientation: lie}
      - {id: right, orientation: lie, beside: bottom, side: right, front: perpendicular, offset_m: 0.1, lateral_m: 0.05}
      - {id: top, orientation: lie, beside: right, side: right, front: perpendicular, offset_m: 0.1, lateral_m: 0.05}
      - {id: left, orientation: lie, beside: top, side: left, front: perpendicular, offset_m: 0.1, lateral_m: -0.05}
notes: >
  Each side is turned 90 degrees from the one before and touches it at a corner; the
  pinwheel leaves a 5 cm x 5 cm opening in the middle (`subta tasks render frame`).
