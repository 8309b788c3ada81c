# Every point-turn transition of the paper's Table I (docs/theory.md §12), in Table I order,
# each one started from rest: the events are 50 s apart instead of Table I's 10-40 s.
# SM (slowest: 36 s), TO and NM all bring the wheels within 0.5° of each target well
# before the next event (tests/test_optimal.py checks SM and TO). NM may never meet
# the simulator's arrival rate criterion (0.005 rad/s): its eq. 15 command can keep a
# wheel hunting at a few mrad/s around the target.
# Each event: t in s, target ICR [x, y] in m (body frame), rotational speed about the
# ICR in rad/s. The first event is the start point; the last one is Table I's stop.

name: transitions_point_turn
mode: point_turn
rover: ../configs/exomars.yaml

events:
  - {t: 1,   icr: [0.0, 0.0],     speed: 0.00}
  - {t: 51,  icr: [1.00, 0.0],    speed: 0.01}
  - {t: 101, icr: [-1.00, 0.0],   speed: -0.01}
  - {t: 151, icr: [1.00, 0.30],   speed: 0.01}
  - {t: 201, icr: [-1.00, -0.30], speed: -0.01}
  - {t: 251, icr: [0.0, 0.0],     speed: 0.01}
  - {t: 301, icr: [0.0, 0.0],     speed: 0.00}
