# Eye-in-hand on a UR5 (issue #15). World frame = the robot's base_link; lengths in mm (the
# URDF's metres are converted, docs/design.md §17).
name: ur5-three-spheres
description: >-
  A camera 50 mm in front of a UR5's tool0 flange looks down at three spheres of radius 20 mm
  on a table. The wrist starts wound up, q6 = 6.0 rad, 0.23 rad below its +2pi limit less
  joint_margin, and F* is the camera 58 mm to the side and turned 0.5 rad further about its
  optical axis. The free-camera plan turns the short way, so the arm following it must turn q6
  past its upper limit: the robot check in result.json names joint q6 (wrist_3_joint) upper.
  The joint-aware plan unwinds the wrist instead, q6 from 6.0 down to 0.22 rad, a turn of
  -331 deg of the image about its centre that keeps the spheres in view.
units: mm
seed: 3
camera:
  image_size: [800, 600]
  K: [[400, 0, 400], [0, 400, 300], [0, 0, 1]]
  K_estimated: [[410, 0, 405], [0, 380, 305], [0, 0, 1]]
  noise: {std_px: 0.5, clip_px: 1.0}
poses:
  # base·FK(robot.q_initial)·hand_eye (may be omitted: it is derived; checked when given)
  initial: {rotvec: [2.766274854592765, -1.4890484248260718, -0.0017689253281031041], t: [380.45230967385487, 232.05090743088377, 378.24125601535155]}
  desired: {rotvec: [2.435008, -1.984471, -0.00168], t: [380.85, 289.732, 381.269]}
target:
  spheres:
    - {center: [383.2, 282.1, 78], radius: 20}
    - {center: [421.6, 205.7, 100], radius: 20}
    - {center: [338.4, 204.7, 60], radius: 20}
  points: []
obstacles: []
planner:
  margins: {image_px: 8, occlusion_deg: 0.8, clearance: 20}
robot:
  model: ur5
  base: {rotvec: [0, 0, 0], t: [0, 0, 0]}
  hand_eye: {rotvec: [0, 0, 0], t: [0, 0, 50]}
  q_initial: [0.3, -1.7, 1.7, -1.57, -1.57, 6.0]
  joint_margin: 0.05
  speed_scale: 1.0
