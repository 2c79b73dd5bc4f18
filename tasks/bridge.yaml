schema_version: 1
name: bridge
description: An arch with a ramp lying on its side against each leg.
goals:
  - name: default
    blocks:
      - {id: leg_left, orientation: stand}
      - {id: leg_right, orientation: stand, beside: leg_left, side: right, front: parallel, gap_m: 0.05}
      - {id: deck, orientation: lie, rests_on: [leg_left, leg_right], at: [right, left], front: parallel}
      - {id: ramp_left, orientation: side-lie, beside: leg_left, side: left, front: parallel, gap_m: 0.0}
      - {id: ramp_right, orientation: side-lie, beside: leg_right, side: right, front: parallel, gap_m: 0.0}
notes: The ramps touch the legs' outer faces; five blocks.
