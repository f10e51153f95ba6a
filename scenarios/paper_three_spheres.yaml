# Shen & Chesi 2012, Sec. 4.2, as docs/design.md §6 states it. World frame = F* (the desired camera).
name: paper-three-spheres
description: >-
  Shen & Chesi 2012, Sec. 4.2: occlusion avoidance among three spheres of radius 2 at
  [-10, 2, 20], [-6, 3, 25] and [5, 5, 20]. F* = (I, 0); F° = (exp([0, pi/3, -pi/6]x),
  [-20, 7, 18]) mm; K_estimated from the paper; the true K is our choice (2.5-5 % calibration
  error). A plain IBVS run of this scene makes two spheres overlap in the image (Fig. 3e).
units: mm
seed: 7
camera:
  image_size: [800, 600]
  K: [[400, 0, 400], [0, 400, 300], [0, 0, 1]]            # true (our choice)
  K_estimated: [[410, 0, 405], [0, 380, 305], [0, 0, 1]]  # the paper's
  noise: {std_px: 0.5, clip_px: 1.0}
poses:
  initial: {rotvec: [0, 1.0471975511965976, -0.5235987755982988], t: [-20, 7, 18]}
  desired: {rotvec: [0, 0, 0], t: [0, 0, 0]}
target:
  spheres:
    - {center: [-10, 2, 20], radius: 2}
    - {center: [-6, 3, 25], radius: 2}
    - {center: [5, 5, 20], radius: 2}
  points: []
obstacles: []
planner:
  degree: {rotation: 4, translation: 4}
  collocation: 50
  # Wider than the paper-like 5 px / 0.5 deg: with this K_estimated (fy 5 % off) the executed
  # path loses ~4 px and ~0.5 deg of the planned margins (issue #6; 0.02 deg were left).
  margins: {image_px: 8, occlusion_deg: 0.8, clearance: 2}
  objective: length
  solver: ipopt
