# Every ackermann transition of the paper's Table I (MATH.md §12), in Table I
# order, each started from rest: the events are 50 s apart, long enough for SM
# and TO to reach each target from rest before the next event (checked in
# tests/test_optimal.py; NM settles within 0.5° in time too, but its eq. 15 command
# can keep a wheel hunting at a few mrad/s, so it may never meet the rate criterion).
# Each event: t in s, target ICR [x, y] in m (body frame), speed in m/s
# (rover centre translational speed).
# The first event is the start point; the last ones repeat Table I's final speed changes.

name: transitions_ackermann
mode: ackermann
rover: ../configs/exomars.yaml

events:
  - {t: 1, icr: [0.0, .inf], speed: 0.02}
  - {t: 51, icr: [0.0, 0.70], speed: 0.02}
  - {t: 101, icr: [0.0, -0.70], speed: 0.02}
  - {t: 151, icr: [0.0, 0.70], speed: 0.02}
  - {t: 201, icr: [0.0, -0.70], speed: 0.02}
  - {t: 251, icr: [0.92, 1.09], speed: 0.02}
  - {t: 301, icr: [-0.92, 1.09], speed: 0.02}
  - {t: 351, icr: [0.92, -1.09], speed: 0.02}
  - {t: 401, icr: [-0.92, -1.09], speed: 0.02}
  - {t: 451, icr: [0.0, .inf], speed: 0.02}
  - {t: 501, icr: [0.0, .inf], speed: 0.00}
