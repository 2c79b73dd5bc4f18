schema_version: 1
name: snake
description: Four lying blocks end to end, each shifted sideways from the last, like a slithering snake.
goals:
  - name: default
    blocks:
      - {id: tail, orientation: lie}
      - {id: body_1, orientation: lie, beside: tail, side: right, front: parallel, gap_m: 0.0, lateral_m: 0.03}
      - {id: body_2, orientation: lie, beside: body_1, side: right, front: parallel, gap_m: 0.0, lateral_m: -0.03}
      - {id: head, orientation: lie, beside: body_2, side: right, front: parallel, gap_m: 0.0, lateral_m: 0.03}
notes: 60 cm long in all, so both arms must share the work. Lateral shifts of 3 cm make the curve.
