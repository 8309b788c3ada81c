# ExoMars rover breadboard, as tested in the paper
# "Steering synchronization for rovers with independently steerable wheels",
# Table II (maximum steering speed and acceleration, rover width and length).
#
# Units: SI and radians, body frame (x forward, y left, z up; paper Fig. 3).
#   wheels[].x, wheels[].y   position of each steering axis, m
#   steering.max_rate        Omega_max, rad/s
#   steering.max_accel       A_max, rad/s^2
#   steering.min/max_angle   mechanical steering range, rad (+-pi/2)
#   drive.max_speed          drive (rolling) speed limit of every wheel, m/s
#   drive.max_accel          drive acceleration limit of every wheel, m/s^2
#
# Table II gives width 1.2 m and length 1.36 m; taken as wheel track and wheelbase
# they put the wheels at x in {+0.68, 0, -0.68} and y = +-0.6 (docs/theory.md §12).
# Wheel names: (F)ront/(C)enter/(R)ear - (L)eft/(R)ight.
#
# The controller, sensors, contact and drive blocks are optional; the values below are the
# defaults (5 Hz controller as in the paper, T = 0.2 s).

name: exomars-breadboard

wheels:
  - {name: FL, x: 0.68, y: 0.60}
  - {name: FR, x: 0.68, y: -0.60}
  - {name: CL, x: 0.0, y: 0.60}
  - {name: CR, x: 0.0, y: -0.60}
  - {name: RL, x: -0.68, y: 0.60}
  - {name: RR, x: -0.68, y: -0.60}

steering:
  max_rate: 0.16          # rad/s, Table II
  max_accel: 0.0302       # rad/s^2, Table II
  min_angle: -1.5707963   # rad, -pi/2
  max_angle: 1.5707963    # rad, +pi/2

controller:
  rate_hz: 5              # Hz
  kv: 1.0                 # 1/s, outer (position) gain K_v
  ka: 4.0                 # 1/s, inner (velocity) gain K_a
  repulsion: 0.5          # 1/m, epsilon of eq. 7 (point-turn mode only)

sensors:
  angle_noise: 0.0        # rad, 1-sigma
  rate_noise: 0.0         # rad/s, 1-sigma

contact:
  lateral_stiffness: 10000.0      # N*s/m, model default (see ContactParams)
  longitudinal_stiffness: 10000.0 # N*s/m
  rolling_resistance: 50.0        # N per rolling wheel, ~0.1 of the load on sand

drive:
  max_speed: 0.05         # m/s per wheel; assumed (Table I's fastest wheel is ~0.045 m/s)
  max_accel: 0.01         # m/s^2 per wheel: Table I's 0.02 m/s drive stops in 2 s

# Optional simulated faults, for example:
# faults:
#   - {wheel: CL, kind: blocked, t: 45.0}
#   - {wheel: FR, kind: slow, t: 30.0, rate_scale: 0.3}
#   - {wheel: RR, kind: dropout, t: 60.0, until: 62.0}
