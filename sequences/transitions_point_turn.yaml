# Every point-turn transition of the paper's Table I (MATH.md §12), in Table I
# order, each started from rest: the events are 60 s apart, long enough for SM,
# NM and TO to finish each one before the next arrives (checked in tests/test_optimal.py).
# Each event: t in s, target ICR [x, y] in m (body frame), speed in rad/s
# (rotational speed about the ICR).
# The first event is the start point; the last ones repeat Table I's final speed changes.

name: transitions_point_turn
mode: point_turn
rover: ../configs/exomars.yaml

events:
  - {t: 1, icr: [0.0, 0.0], speed: 0.00}
  - {t: 61, icr: [1.00, 0.0], speed: 0.01}
  - {t: 121, icr: [-1.00, 0.0], speed: -0.01}
  - {t: 181, icr: [1.00, 0.30], speed: 0.01}
  - {t: 241, icr: [-1.00, -0.30], speed: -0.01}
  - {t: 301, icr: [0.0, 0.0], speed: 0.01}
  - {t: 361, icr: [0.0, 0.0], speed: 0.00}
