schema_version: 1
name: tower
description: "Our design: four lying blocks stacked centred, each turned 90 degrees from the one below."
goals:
  - name: default
    blocks:
      - {id: level_1, orientation: lie}
      - {id: level_2, orientation: lie, rests_on: level_1, at: center, front: perpendicular}
      - {id: level_3, orientation: lie, rests_on: level_2, at: center, front: perpendicular}
      - {id: level_4, orientation: lie, rests_on: level_3, at: center, front: perpendicular}
notes: Tests vertical precision and stacking; no lateral reach needed.
