# An eight-wheel rover for the imperfect-plant tests (not the paper's): four axles.
name: eight-wheel
wheels:
  - {name: A1L, x: 1.05, y: 0.65}
  - {name: A1R, x: 1.05, y: -0.65}
  - {name: A2L, x: 0.35, y: 0.65}
  - {name: A2R, x: 0.35, y: -0.65}
  - {name: A3L, x: -0.35, y: 0.65}
  - {name: A3R, x: -0.35, y: -0.65}
  - {name: A4L, x: -1.05, y: 0.65}
  - {name: A4R, x: -1.05, y: -0.65}
steering:
  max_rate: 0.14
  max_accel: 0.025
