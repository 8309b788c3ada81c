# Ackermann test sequence of the paper's Table I (docs/theory.md §12).
# Each event: t in s, target ICR [x, y] in m (body frame), speed of the rover centre
# in m/s. [0.0, .inf] is the ICR at infinity straight ahead: all wheels straight.
# Duration defaults to the last event time + 20 s.

name: ackermann
mode: ackermann
rover: ../configs/exomars.yaml

events:
  - {t: 1,   icr: [0.0, .inf],   speed: 0.02}
  - {t: 10,  icr: [0.0, 0.70],   speed: 0.02}
  - {t: 20,  icr: [0.0, -0.70],  speed: 0.02}
  - {t: 40,  icr: [0.0, 0.70],   speed: 0.02}
  - {t: 60,  icr: [0.0, -0.70],  speed: 0.02}
  - {t: 80,  icr: [0.92, 1.09],  speed: 0.02}
  - {t: 100, icr: [-0.92, 1.09], speed: 0.02}
  - {t: 120, icr: [0.92, -1.09], speed: 0.02}
  - {t: 140, icr: [-0.92, -1.09], speed: 0.02}
  - {t: 160, icr: [0.0, .inf],   speed: 0.02}
  - {t: 170, icr: [0.0, .inf],   speed: 0.00}
