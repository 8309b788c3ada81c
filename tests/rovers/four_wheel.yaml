# A four-wheel rover for the imperfect-plant tests (not the paper's): narrower and
# shorter than the breadboard, with other steering limits.
name: four-wheel
wheels:
  - {name: FL, x: 0.50, y: 0.45}
  - {name: FR, x: 0.50, y: -0.45}
  - {name: RL, x: -0.50, y: 0.45}
  - {name: RR, x: -0.50, y: -0.45}
steering:
  max_rate: 0.20
  max_accel: 0.040
