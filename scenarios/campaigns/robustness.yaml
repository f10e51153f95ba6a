# The paper's claim of robustness, measured: its two scenes under image noise and calibration
# error, 200 runs each (issue #9). Run with:
#   vsplan campaign scenarios/campaigns/robustness.yaml -o out/robustness
# Each run redraws K_estimated from the true K (every one of fx, fy, cx, cy off by 0-5 %, random
# sign), so the scenes' own K_estimated is replaced; the noise is 0.5 px clipped at 1 px
# ("normally distributed within (-1, 1) px", docs/design.md §6); the poses are the paper's.
name: robustness
description: >-
  Shen & Chesi 2012, Sec. 4.1 and 4.2 scenes, 200 runs each: image noise 0.5 px (clipped at
  1 px) and a calibration error of up to 5 % on each intrinsic; success rate and constraint
  violations of vsplan vs plain IBVS.
seed: 2012
runs: 200
scenes:
  - scenario: ../paper_three_spheres.yaml
  - scenario: ../paper_sphere_points_obstacle.yaml
perturbation:
  noise_std_px: 0.5
  noise_clip_px: 1.0
  calibration_pct: [0, 5]
timeout_s: 600
