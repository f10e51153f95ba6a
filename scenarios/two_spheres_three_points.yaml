name: two-spheres-three-points
description: >-
  A mixed target of two spheres and three points (two spheres alone leave the rotation about
  the line through their centres free; the points fix it). The camera starts above and to the
  left, level with the far side of the target, rotated by 123 deg. On the straight line points
  pass behind the spheres and the target leaves the bottom of the image; with
  point_occlusion = cone every point/sphere pair is tested exactly (docs/math.md §3). World frame = F*.
units: mm
seed: 3
camera:
  image_size: [800, 600]
  K: [[500, 0, 400], [0, 500, 300], [0, 0, 1]]
  K_estimated: [[490, 0, 395], [0, 505, 306], [0, 0, 1]]
  noise: {std_px: 0.5, clip_px: 1.0}
poses:
  initial: {rotvec: [-0.7516, 1.8146, 0.8459], t: [-14.9, -24.1, 33.8]}
  desired: {rotvec: [0, 0, 0], t: [0, 0, 0]}
target:
  spheres:
    - {center: [-5, 1, 24], radius: 2.5}
    - {center: [6, -2, 28], radius: 3}
  points: [[0, -7, 22], [3, 6, 24], [-8, 6, 27]]
obstacles: []
planner:
  point_occlusion: cone
