schema_version: 1
name: wall-12
description: "Planner benchmark: a stepped running-bond wall of twelve lying blocks in three courses (5, 4, 3)."
goals:
  - name: default
    blocks:
      - {id: c1_1, orientation: lie}
      - {id: c1_2, orientation: lie, beside: c1_1, side: right, front: parallel, gap_m: 0.0}
      - {id: c1_3, orientation: lie, beside: c1_2, side: right, front: parallel, gap_m: 0.0}
      - {id: c1_4, orientation: lie, beside: c1_3, side: right, front: parallel, gap_m: 0.0}
      - {id: c1_5, orientation: lie, beside: c1_4, side: right, front: parallel, gap_m: 0.0}
      - {id: c2_1, orientation: lie, rests_on: [c1_1, c1_2], at: [right, left], front: parallel}
      - {id: c2_2, orientation: lie, rests_on: [c1_2, c1_3], at: [right, left], front: parallel}
      - {id: c2_3, orientation: lie, rests_on: [c1_3, c1_4], at: [right, left], front: parallel}
      - {id: c2_4, orientation: lie, rests_on: [c1_4, c1_5], at: [right, left], front: parallel}
      - {id: c3_1, orientation: lie, rests_on: [c2_1, c2_2], at: [right, left], front: parallel}
      - {id: c3_2, orientation: lie, rests_on: [c2_2, c2_3], at: [right, left], front: parallel}
      - {id: c3_3, orientation: lie, rests_on: [c2_3, c2_4], at: [right, left], front: parallel}
notes: >
  Written for the task planner's benchmark (docs/benchmarks.md): twelve identical lying
  blocks, every upper block centred over the joint of the two below it. 75 cm long, so
  both arms share it. The many equal labels make the graph edit distance search work.
