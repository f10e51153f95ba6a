name: fly-around-180
description: >-
  A 180 deg fly-around: the camera starts 30 mm behind the target looking back at it
  (rotated by 180 deg about the vertical axis) and must end on the other side, 30 mm in
  front of it. The straight line passes through the target, so the path must go round it
  while keeping all four spheres in view and apart in the image. World frame = F*.
units: mm
seed: 9
camera:
  image_size: [800, 600]
  K: [[400, 0, 400], [0, 400, 300], [0, 0, 1]]
  K_estimated: [[403, 0, 402], [0, 398, 301], [0, 0, 1]]
  noise: {std_px: 0.5, clip_px: 1.0}
poses:
  initial: {rotvec: [0, 3.141592653589793, 0], t: [0, 0, 60]}
  desired: {rotvec: [0, 0, 0], t: [0, 0, 0]}
target:
  spheres:
    - {center: [-6, -3, 30], radius: 1.5}
    - {center: [5, -4, 32], radius: 2}
    - {center: [4, 5, 28], radius: 1.5}
    - {center: [-3, 4, 30], radius: 1.2}
  points: []
obstacles: []
planner:
  # Wide enough for the calibration error (K_estimated is a few px off K near the borders).
  margins: {image_px: 10}
  # Measured on an idle machine: plan stage 8.6 s adaptive against 31 s uniform here.
  transcription: adaptive
