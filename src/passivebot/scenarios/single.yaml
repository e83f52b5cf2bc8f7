# One PRP carrying a small object (Section II): the robot controls the position only; the
# free joint lets the object turn freely, so the orientation error is not controlled.
name: single
description: One PRP under a small object on the paper path (Section II)
robots:
  - attachment: [0.0, 0.0]
object:
  mass: 10.0
  size: [0.6, 0.6]
human:
  model: pusher
  # The free joint passes no moment, so a push anywhere but at the joint would spin the
  # object about it: the human pushes at the joint. The orientation is not controlled.
  handle: [0.0, 0.0]
  speed: 0.3
  gain: 100.0
  max_force: 40.0
  # Along the path, not along the object's heading (which nothing controls).
  direction: path
path:
  kind: paper
controller:
  name: distributed
  kp: 200.0
  kd: 80.0
dt: 0.001
control_period: 0.005
duration: 30.0
record_rate: 100.0
seed: 0
initial_offset:
  position: [0.0, 0.05]
  heading_deg: 0.0
