schema_version: 1
name: stack-20
description: "Planner benchmark: ten crossed layers of two lying blocks side by side, twenty blocks in all."
goals:
  - name: default
    blocks:
      - {id: l1_a, orientation: lie}
      - {id: l1_b, orientation: lie, beside: l1_a, side: right, front: parallel, gap_m: 0.0, offset_m: 0.0, lateral_m: 0.05}
      - {id: l2_a, orientation: lie, rests_on: [l1_a, l1_b], front: perpendicular, offset_m: -0.025}
      - {id: l2_b, orientation: lie, rests_on: [l1_a, l1_b], front: perpendicular, offset_m: 0.025}
      - {id: l3_a, orientation: lie, rests_on: [l2_a, l2_b], front: perpendicular, offset_m: -0.025}
      - {id: l3_b, orientation: lie, rests_on: [l2_a, l2_b], front: perpendicular, offset_m: 0.025}
      - {id: l4_a, orientation: lie, rests_on: [l3_a, l3_b], front: perpendicular, offset_m: 0.025}
      - {id: l4_b, orientation: lie, rests_on: [l3_a, l3_b], front: perpendicular, offset_m: -0.025}
      - {id: l5_a, orientation: lie, rests_on: [l4_a, l4_b], front: perpendicular, offset_m: 0.025}
      - {id: l5_b, orientation: lie, rests_on: [l4_a, l4_b], front: perpendicular, offset_m: -0.025}
      - {id: l6_a, orientation: lie, rests_on: [l5_a, l5_b], front: perpendicular, offset_m: -0.025}
      - {id: l6_b, orientation: lie, rests_on: [l5_a, l5_b], front: perpendicular, offset_m: 0.025}
      - {id: l7_a, orientation: lie, rests_on: [l6_a, l6_b], front: perpendicular, offset_m: -0.025}
      - {id: l7_b, orientation: lie, rests_on: [l6_a, l6_b], front: perpendicular, offset_m: 0.025}
      - {id: l8_a, orientation: lie, rests_on: [l7_a, l7_b], front: perpendicular, offset_m: 0.025}
      - {id: l8_b, orientation: lie, rests_on: [l7_a, l7_b], front: perpendicular, offset_m: -0.025}
      - {id: l9_a, orientation: lie, rests_on: [l8_a, l8_b], front: perpendicular, offset_m: 0.025}
      - {id: l9_b, orientation: lie, rests_on: [l8_a, l8_b], front: perpendicular, offset_m: -0.025}
      - {id: l10_a, orientation: lie, rests_on: [l9_a, l9_b], front: perpendicular, offset_m: -0.025}
      - {id: l10_b, orientation: lie, rests_on: [l9_a, l9_b], front: perpendicular, offset_m: 0.025}
notes: >
  Written for the task planner's benchmark (docs/benchmarks.md): a 30 cm log-cabin stack.
  Each layer is two lying blocks touching along their long faces; the layer above is turned
  90 degrees and each of its blocks rests on both blocks below, 2.5 cm off their centre.
