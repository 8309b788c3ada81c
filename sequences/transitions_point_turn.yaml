# Every point-turn transition of the paper's Table I (MATH.md §12), in Table I
# order, each started from rest: the events are 50 s apart, long enough for SM
# and TO to reach each target from rest before the next event (checked in
# tests/test_optimal.py; NM settles within 0.5° in time too, but its eq. 15 command
# can keep a wheel hunting at a few mrad/s, so it may never meet the rate criterion).
# Each event: t in s, target ICR [x, y] in m (body frame), speed in rad/s
# (rotational speed about the ICR).
# The first event is the start point; the last ones repeat Table I's final speed changes.

name: transitions_point_turn
mode: point_turn
rover: ../configs/exomars.yaml

events:
  - {t: 1, icr: [0.0, 0.0], speed: 0.00}
  - {t: 51, icr: [1.00, 0.0], speed: 0.01}
  - {t: 101, icr: [-1.00, 0.0], speed: -0.01}
  - {t: 151, icr: [1.00, 0.30], speed: 0.01}
  - {t: 201, icr: [-1.00, -0.30], speed: -0.01}
  - {t: 251, icr: [0.0, 0.0], speed: 0.01}
  - {t: 301, icr: [0.0, 0.0], speed: 0.00}
