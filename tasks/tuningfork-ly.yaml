schema_version: 1
name: tuningfork-ly
description: "A tuning fork lying flat: a handle, a crossbar and two prongs."
goals:
  - name: default
    blocks:
      - {id: handle, orientation: lie}
      - {id: crossbar, orientation: lie, beside: handle, side: right, front: perpendicular, gap_m: 0.0}
      - {id: prong_a, orientation: lie, beside: crossbar, side: right, front: perpendicular, gap_m: 0.0, offset_m: 0.05, lateral_m: -0.1}
      - {id: prong_b, orientation: lie, beside: crossbar, side: left, front: perpendicular, gap_m: 0.0, offset_m: 0.05, lateral_m: -0.1}
notes: >
  "ly" read as "lying": every block lies flat. The prongs leave a 5 cm slot between them.
