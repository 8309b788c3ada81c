# Every Ackermann transition of the paper's Table I (docs/theory.md §12), in Table I order,
# each one started from rest: the events are 50 s apart instead of Table I's 10-20 s.
# SM (slowest: 28 s), TO and NM all bring the wheels within 0.5° of each target well
# before the next event (tests/test_optimal.py checks SM and TO). NM may never meet
# the simulator's arrival rate criterion (0.005 rad/s): its eq. 15 command can keep a
# wheel hunting at a few mrad/s around the target.
# Each event: t in s, target ICR [x, y] in m (body frame), speed of the rover centre
# in m/s. [0.0, .inf] is the ICR at infinity straight ahead: all wheels straight.
# The first event is the start point; the last one is Table I's stop.

name: transitions_ackermann
mode: ackermann
rover: ../configs/exomars.yaml

events:
  - {t: 1,   icr: [0.0, .inf],    speed: 0.02}
  - {t: 51,  icr: [0.0, 0.70],    speed: 0.02}
  - {t: 101, icr: [0.0, -0.70],   speed: 0.02}
  - {t: 151, icr: [0.0, 0.70],    speed: 0.02}
  - {t: 201, icr: [0.0, -0.70],   speed: 0.02}
  - {t: 251, icr: [0.92, 1.09],   speed: 0.02}
  - {t: 301, icr: [-0.92, 1.09],  speed: 0.02}
  - {t: 351, icr: [0.92, -1.09],  speed: 0.02}
  - {t: 401, icr: [-0.92, -1.09], speed: 0.02}
  - {t: 451, icr: [0.0, .inf],    speed: 0.02}
  - {t: 501, icr: [0.0, .inf],    speed: 0.00}
