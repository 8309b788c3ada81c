# Every ackermann transition of the paper's Table I (MATH.md §12), in Table I
# order, each started from rest: the events are 60 s apart, long enough for SM,
# NM and TO to finish each one before the next arrives (checked in tests/test_optimal.py).
# Each event: t in s, target ICR [x, y] in m (body frame), speed in m/s
# (rover centre translational speed).
# The first event is the start point; the last ones repeat Table I's final speed changes.

name: transitions_ackermann
mode: ackermann
rover: ../configs/exomars.yaml

events:
  - {t: 1, icr: [0.0, .inf], speed: 0.02}
  - {t: 61, icr: [0.0, 0.70], speed: 0.02}
  - {t: 121, icr: [0.0, -0.70], speed: 0.02}
  - {t: 181, icr: [0.0, 0.70], speed: 0.02}
  - {t: 241, icr: [0.0, -0.70], speed: 0.02}
  - {t: 301, icr: [0.92, 1.09], speed: 0.02}
  - {t: 361, icr: [-0.92, 1.09], speed: 0.02}
  - {t: 421, icr: [0.92, -1.09], speed: 0.02}
  - {t: 481, icr: [-0.92, -1.09], speed: 0.02}
  - {t: 541, icr: [0.0, .inf], speed: 0.02}
  - {t: 601, icr: [0.0, .inf], speed: 0.00}
