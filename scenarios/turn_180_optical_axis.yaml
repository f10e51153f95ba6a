name: turn-180-optical-axis
description: >-
  Chaumette's classic: the camera must turn by 180 deg about its optical axis, with a small
  offset along it. Plain image-based servoing (the baseline) fails on this: the features move
  along straight lines through the image centre, and the camera retreats along the optical
  axis instead of turning. Four spheres of four sizes at the corners of a square centred on the optical axis, 30 mm
  in front of the camera: the sizes tell the two ends apart, the centroids do not. The planner's path turns about a pivot halfway along the turn and
  tries both directions of it. World frame = F*.
units: mm
seed: 5
camera:
  image_size: [800, 600]
  K: [[400, 0, 400], [0, 400, 300], [0, 0, 1]]
  K_estimated: [[410, 0, 405], [0, 390, 304], [0, 0, 1]]
  noise: {std_px: 0.5, clip_px: 1.0}
poses:
  initial: {rotvec: [0, 0, 3.141592653589793], t: [0, 0, -3]}
  desired: {rotvec: [0, 0, 0], t: [0, 0, 0]}
target:
  spheres:
    - {center: [-5, -5, 30], radius: 1.2}
    - {center: [5, -5, 30], radius: 1.5}
    - {center: [5, 5, 30], radius: 1.8}
    - {center: [-5, 5, 30], radius: 2.1}
  points: []
obstacles: []
