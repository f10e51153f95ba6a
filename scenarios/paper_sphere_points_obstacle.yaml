# Shen & Chesi 2012, Sec. 4.1, as docs/design.md §6 states it. World frame = F* (the desired camera).
name: paper-sphere-points-obstacle
description: >-
  Shen & Chesi 2012, Sec. 4.1: one sphere (r = 3 at [0, 0, 20]) and two points with an obstacle.
  F* = (I, 0); F° = (exp([pi/12, pi/4, -pi/6]x), [-35, 10, 10]) mm; K_estimated from the paper.
  Chosen here (the paper does not give them): the points [6, 4, 20] and [-5, -6, 22], the
  axis-aligned box centred at [-16, 4, 2] of size [10, 12, 14] that blocks the straight path and
  the path a plain IBVS takes, clearance 2 mm, and the true K (about 1.5 % calibration error).
units: mm
seed: 1
camera:
  image_size: [800, 600]
  K: [[500, 0, 400], [0, 500, 300], [0, 0, 1]]            # true (our choice)
  K_estimated: [[508, 0, 403], [0, 496, 302], [0, 0, 1]]  # the paper's
  noise: {std_px: 0.5, clip_px: 1.0}                      # "normally distributed within (-1, 1) px"
poses:
  initial: {rotvec: [0.2617993877991494, 0.7853981633974483, -0.5235987755982988], t: [-35, 10, 10]}
  desired: {rotvec: [0, 0, 0], t: [0, 0, 0]}
target:
  spheres:
    - {center: [0, 0, 20], radius: 3}
  points: [[6, 4, 20], [-5, -6, 22]]
obstacles:
  - {box: {center: [-16, 4, 2], size: [10, 12, 14]}}
planner:
  degree: {rotation: 4, translation: 4}
  collocation: 50
  margins: {image_px: 5, occlusion_deg: 0.5, clearance: 2}
  objective: length
  solver: ipopt
