# Two PRPs side by side on an S-shaped path: the turn direction changes, so each robot in turn
# is the one asked for force along its own motion.
name: slalom
description: Two PRPs side by side on an S-shaped path
robots:
  - attachment: [0.0, 0.25]
  - attachment: [0.0, -0.25]
object:
  mass: 20.0
  size: [1.2, 0.6]
human:
  model: pusher
  handle: [-0.6, 0.0]
  speed: 0.3
  gain: 150.0
  max_force: 60.0
path:
  kind: slalom
  radius: 1.0
  turn_deg: 45.0
  n_bends: 4
  lead: 0.6
controller:
  name: distributed
  kp: 200.0
  kd: 80.0
dt: 0.001
control_period: 0.005
duration: 40.0
record_rate: 100.0
seed: 0
initial_offset:
  position: [0.0, 0.05]
  heading_deg: 5.0
