# Two PRPs carry one object with a human along the stand-in for the paper's Fig. 9 path.
# The robots stand side by side ACROSS the direction of travel (object heading = travel
# direction +x): turning the object then asks the outer robot for force along its own motion,
# which a brake cannot give (the paper's Fig. 8). Values the paper does not give: see the
# docstring of passivebot.scenario.
name: paper
description: Two PRPs side by side across the travel direction, paper path (Fig. 8/9 situation)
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
