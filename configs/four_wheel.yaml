# A four-wheel rover for tests and the optimum table: the breadboard without its
# centre wheels (wheels at x = +-0.68 m, y = +-0.6 m), same steering limits.
# Units as in exomars.yaml (SI, radians, body frame).
name: four-wheel

wheels:
  - {name: FL, x: 0.68, y: 0.60}
  - {name: FR, x: 0.68, y: -0.60}
  - {name: RL, x: -0.68, y: 0.60}
  - {name: RR, x: -0.68, y: -0.60}

steering:
  max_rate: 0.16          # rad/s
  max_accel: 0.0302       # rad/s^2
