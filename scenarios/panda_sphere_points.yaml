# Eye-in-hand on a Franka Panda (issue #15). World frame = the robot's panda_link0; lengths in
# metres (the URDF's unit). The camera sits on a bracket 0.2 m along the flange's x axis.
name: panda-sphere-points
description: >-
  A camera on a 0.2 m bracket beside a Panda's flange (panda_link8) looks down from 0.3 m at a
  ball and three points on a table, 0.62 m out from the base. F° and F* differ by a 120 deg
  turn about the optical axis, both reachable inside the joint limits. The free-camera plan is
  the pure turn; halfway through it the bracket points outwards and would need the flange
  0.82 m out: the wrist is then 0.736 m from the shoulder, more than the 0.719 m the elbow
  (joint q4) reaches inside its limits, so every joint path following the free-camera plan
  leaves the arm's reach. The robot check in result.json says where it is lost (its first
  violation is joint q4's speed as the arm stretches for it). The joint-aware plan turns the
  camera the other way round, -240 deg about its optical axis (the wrist q7 from 2.43 rad
  towards its lower limit), inside the reach, the limits and the speeds.
units: m
seed: 5
camera:
  image_size: [800, 600]
  K: [[400, 0, 400], [0, 400, 300], [0, 0, 1]]
  K_estimated: [[410, 0, 405], [0, 380, 305], [0, 0, 1]]
  noise: {std_px: 0.5, clip_px: 1.0}
poses:
  # base·FK(robot.q_initial)·hand_eye (may be omitted: it is derived; checked when given)
  initial: {rotvec: [1.5707963068651423, -2.720699011752399, -0.000000032527384496426615], t: [0.6199999908379619, -0.0000000019618362490092522, 0.2999999794333954]}
  desired: {rotvec: [1.5707963268, 2.7206990464, 0.0], t: [0.62, 0.0, 0.3]}
target:
  spheres:
    - {center: [0.62, 0.0, 0.03], radius: 0.02}
  points: [[0.66, 0.04, 0.0], [0.58, 0.05, 0.0], [0.6, -0.05, 0.0]]
obstacles: []
planner:
  margins: {image_px: 8, occlusion_deg: 0.8, clearance: 0.02, visibility: 0.005}
robot:
  model: panda
  base: {rotvec: [0, 0, 0], t: [0, 0, 0]}
  hand_eye: {rotvec: [0, 0, 0], t: [0.2, 0, 0]}
  q_initial: [0.0558272, 0.755322, 0.2545442, -1.308447, -0.1947326, 2.0397057, 2.4263311]
  joint_margin: 0.05
