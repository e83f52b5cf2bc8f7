# One PRP carrying a small object (Section II): the robot controls the position only; the
# free joint lets the object turn freely, so the orientation error is not controlled.
name: single
description: One PRP with a small object on a straight line then the paper path
robots:
  - attachment: [0.0, 0.0]
object:
  mass: 10.0
  size: [0.6, 0.6]
human:
  model: pusher
  handle: [-0.3, 0.0]
  speed: 0.3
  gain: 40.0
  max_force: 40.0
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
