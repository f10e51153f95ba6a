# Success rate and plan time against the rotation the plan must make, 0-180 deg (issue #16).
# Run with:
#   vsplan campaign scenarios/campaigns/rotation_sweep.yaml -o out/rotation_sweep
# (docs/performance.md: the spec as it is, with --timeout 60 --workers 1; --runs 3 for a quick look)
# Every run generates a new scene (four spheres, no obstacle) whose initial pose is rotated
# from the desired one by an angle drawn from its scene's range, about a random axis, with the
# camera on its optical axis through the target (near 180 deg about an axis across the view it
# looks back at the target from behind: a fly-around). The last scene turns by exactly 180 deg.
# figures/success_vs_rotation.png plots the success rate and the plan solve time against that
# angle, all scenes pooled; scripts/rotation_sweep_compare.py runs the same scenes through
# another vsplan checkout.
name: rotation-sweep
description: >-
  Generated four-sphere scenes with the initial rotation in 30 deg bins from 0 to 150 deg,
  then 150-170, 170-180 and exactly 180 deg, 10 runs each: success rate and plan time vs
  rotation.
seed: 16
runs: 10
scenes:
  - {name: rot-000-030, generator: {spheres: 4, obstacles: 0, rotation_deg: [0, 30]}}
  - {name: rot-030-060, generator: {spheres: 4, obstacles: 0, rotation_deg: [30, 60]}}
  - {name: rot-060-090, generator: {spheres: 4, obstacles: 0, rotation_deg: [60, 90]}}
  - {name: rot-090-120, generator: {spheres: 4, obstacles: 0, rotation_deg: [90, 120]}}
  - {name: rot-120-150, generator: {spheres: 4, obstacles: 0, rotation_deg: [120, 150]}}
  - {name: rot-150-170, generator: {spheres: 4, obstacles: 0, rotation_deg: [150, 170]}}
  - {name: rot-170-180, generator: {spheres: 4, obstacles: 0, rotation_deg: [170, 180]}}
  - {name: rot-180, generator: {spheres: 4, obstacles: 0, rotation_deg: 180}}
timeout_s: 120
