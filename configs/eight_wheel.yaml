# An eight-wheel rover for tests and the optimum table: four axles at
# x = +-1.0 and +-0.35 m, track 1.2 m, and faster steering than the breadboard.
# Units as in exomars.yaml (SI, radians, body frame).
name: eight-wheel

wheels:
  - {name: A1L, x: 1.0, y: 0.60}
  - {name: A1R, x: 1.0, y: -0.60}
  - {name: A2L, x: 0.35, y: 0.60}
  - {name: A2R, x: 0.35, y: -0.60}
  - {name: A3L, x: -0.35, y: 0.60}
  - {name: A3R, x: -0.35, y: -0.60}
  - {name: A4L, x: -1.0, y: 0.60}
  - {name: A4R, x: -1.0, y: -0.60}

steering:
  max_rate: 0.2           # rad/s
  max_accel: 0.05         # rad/s^2

drive:
  max_speed: 0.08         # m/s
  max_accel: 0.02         # m/s^2
