schema_version: 1
name: horse
description: Legs, a lying body across them, a standing neck at the front and a lying tail at the back.
goals:
  - name: default
    blocks:
      - {id: leg_front, orientation: stand}
      - {id: leg_back, orientation: stand, beside: leg_front, side: right, front: parallel, gap_m: 0.05}
      - {id: body, orientation: lie, rests_on: [leg_front, leg_back], at: [right, left], front: parallel}
      - {id: neck, orientation: stand, rests_on: body, at: left, front: parallel}
      - {id: tail, orientation: lie, rests_on: body, at: right, front: perpendicular}
  - name: tail-side-lie
    blocks:
      - {id: leg_front, orientation: stand}
      - {id: leg_back, orientation: stand, beside: leg_front, side: right, front: parallel, gap_m: 0.05}
      - {id: body, orientation: lie, rests_on: [leg_front, leg_back], at: [right, left], front: parallel}
      - {id: neck, orientation: stand, rests_on: body, at: left, front: parallel}
      - {id: tail, orientation: side-lie, rests_on: body, at: right, front: perpendicular}
notes: >
  Two goal variants: people build the tail lying or on its side; the planner picks the
  variant closest to the scene. The neck stands flush with the body's left end.
