# Point-turn test sequence of the paper's Table I (docs/theory.md §12).
# Each event: t in s, target ICR [x, y] in m (body frame), rotational speed about
# the ICR in rad/s. Point-turn ICRs lie inside the strip |y| < 0.6 m between the
# wheel rows. Duration defaults to the last event time + 20 s.

name: point_turn
mode: point_turn
rover: ../configs/exomars.yaml

events:
  - {t: 1,   icr: [0.0, 0.0],    speed: 0.00}
  - {t: 10,  icr: [1.00, 0.0],   speed: 0.01}
  - {t: 30,  icr: [-1.00, 0.0],  speed: -0.01}
  - {t: 60,  icr: [1.00, 0.30],  speed: 0.01}
  - {t: 90,  icr: [-1.00, -0.30], speed: -0.01}
  - {t: 130, icr: [0.0, 0.0],    speed: 0.01}
  - {t: 150, icr: [0.0, 0.0],    speed: 0.00}
