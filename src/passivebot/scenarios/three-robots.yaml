# Three PRPs under a long object (2.4 m x 0.6 m, 35 kg) on the paper path.
name: three-robots
description: Three PRPs in a row under a long object, paper path
robots:
  - attachment: [0.9, 0.0]
  - attachment: [0.0, 0.0]
  - attachment: [-0.9, 0.0]
object:
  mass: 35.0
  size: [2.4, 0.6]
human:
  model: pusher
  handle: [-1.2, 0.0]
  speed: 0.3
  gain: 200.0
  max_force: 80.0
path:
  kind: paper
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
  heading_deg: 3.0
