# Eye-in-hand on a UR5 (issue #15). World frame = the robot's base_link; lengths in mm (the
# URDF's metres are converted, docs/design.md §15).
name: ur5-three-spheres
description: >-
  A camera 50 mm in front of a UR5's tool0 flange looks down at three spheres of radius 20 mm
  on a table. The arm starts wound up, its shoulder pan at q1 = 6.0 rad, 0.23 rad below its
  +2pi limit less joint_margin; F* (the camera 0.5 rad further round the base) is reachable
  inside the limits (at q1 = 0.22 rad). The free-camera plan is short and feasible in the image,
  but the arm following it from q_initial must turn q1 past its upper limit: the robot check in
  result.json names joint q1 (shoulder_pan_joint) upper.
units: mm
seed: 3
camera:
  image_size: [800, 600]
  K: [[400, 0, 400], [0, 400, 300], [0, 0, 1]]
  K_estimated: [[410, 0, 405], [0, 380, 305], [0, 0, 1]]
  noise: {std_px: 0.5, clip_px: 1.0}
poses:
  # base·FK(robot.q_initial)·hand_eye (may be omitted: it is derived; checked when given)
  initial: {rotvec: [-2.0088799909277686, 2.415234003048683, 0.0017615203772769629], t: [444.7093028089297, 28.726635216520187, 378.24125601535155]}
  desired: {rotvec: [-2.221248, 2.184183, -0.019783], t: [356.093, 231.726, 436.49]}
target:
  spheres:
    - {center: [362, 97, 100], radius: 20}
    - {center: [426, 163, 130], radius: 20}
    - {center: [423, 93, 70], radius: 20}
  points: []
obstacles: []
planner:
  margins: {image_px: 8, occlusion_deg: 0.8, clearance: 20}
robot:
  model: ur5
  base: {rotvec: [0, 0, 0], t: [0, 0, 0]}
  hand_eye: {rotvec: [0, 0, 0], t: [0, 0, 50]}
  q_initial: [6.1, -1.7, 1.7, -1.57, -1.57, 0.0]
  joint_margin: 0.05
  speed_scale: 1.0
