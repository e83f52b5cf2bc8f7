# The paper scenario with the two PRPs one behind the other along the direction of travel.
name: paper-inline
description: Two PRPs one behind the other along the travel direction, paper path
robots:
  - attachment: [0.4, 0.0]
  - attachment: [-0.4, 0.0]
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
  heading_deg: 5.0
