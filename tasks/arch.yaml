schema_version: 1
name: arch
description: Two standing legs bridged by one lying lintel, the smallest structure with a span.
goals:
  - name: default
    blocks:
      - {id: leg_left, orientation: stand}
      - {id: leg_right, orientation: stand, beside: leg_left, side: right, front: parallel, gap_m: 0.05}
      - {id: lintel, orientation: lie, rests_on: [leg_left, leg_right], at: [right, left], front: parallel}
notes: >
  The paper shows Arch inside Bridge and Horse; here both contain this exact arch, so the
  overlap is derived from the graphs. Leg gap 5 cm so the 15 cm lintel rests on both legs.
