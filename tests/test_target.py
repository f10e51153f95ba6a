"""vsplan.target: stacked features and interaction matrices against the oracles of
tests/oracles.py, and the rank check that a target constrains all 6 degrees of freedom."""

from __future__ import annotations

import re

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from oracles import numeric_interaction, silhouette_moments
from vsplan.geometry import Pose
from vsplan.target import (
    Point,
    Sphere,
    Target,
    check_target_rank,
    features_at,
    features_from_centers,
    interaction_at,
    stacked_feature_expr,
)

# The paper's scenes (docs/design.md §6) seen from their desired pose F* = (I, 0).
THREE_SPHERES = Target([Sphere([-10, 2, 20], 2), Sphere([-6, 3, 25], 2), Sphere([5, 5, 20], 2)])
SPHERE_TWO_POINTS = Target([Sphere([0, 0, 20], 3)], [Point([6, 4, 20]), Point([-5, -6, 22])])
OFF_POSE = Pose(Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix(), [1.0, -2.0, -3.0])


def oracle_features(target: Target, centers_cam: np.ndarray) -> np.ndarray:
    """Stacked features from the oracles: quadrature moments for spheres, division for points."""
    out = []
    for c, e in zip(centers_cam, target.entities):
        out.append(silhouette_moments(c, e.radius).feature() if e.kind == "sphere" else c[:2] / c[2])
    return np.concatenate(out)


def camera_coordinates(pose: Pose, P: np.ndarray) -> np.ndarray:
    """R^T (P - t) through the homogeneous inverse (independent of geometry.camera_from_parent)."""
    Tinv = np.linalg.inv(np.block([[pose.R, pose.t[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]))
    return (np.column_stack([P, np.ones(len(P))]) @ Tinv.T)[:, :3]


MIXED = Target([Sphere([-2, 1, 15], 1.5), Sphere([3, -1, 18], 2.0)],
               [Point([1, 2, 12]), Point([-4, -3, 16]), Point([0.5, 0.5, 9])])


@pytest.mark.parametrize("target", [THREE_SPHERES, SPHERE_TWO_POINTS, MIXED])
@pytest.mark.parametrize("pose", [Pose.identity(), OFF_POSE])
def test_stacked_features_and_interaction_match_oracles(target, pose, record_error):
    centers = camera_coordinates(pose, target.centers)
    s = features_at(target, pose)
    assert s.shape == (target.feature_size,)
    e_s = np.max(np.abs(s - oracle_features(target, centers)))
    L = interaction_at(target, pose)
    assert L.shape == (target.feature_size, 6)
    L_fd = numeric_interaction(lambda C: oracle_features(target, C), centers)
    e_L = np.max(np.abs(L - L_fd).max(axis=1) / np.abs(L_fd).max(axis=1))
    record_error("stacked features vs oracles (abs)", e_s)
    record_error("stacked L vs FD of oracle features (rel/row)", e_L)
    assert e_s < 1e-12 and e_L < 1e-6
    # The symbolic stacking (planner side) gives the same numbers in the same order.
    sym = stacked_feature_expr(target, [ca.DM(c) for c in centers], target.radii)
    assert np.allclose(np.array(ca.evalf(sym)).ravel(), s, rtol=0, atol=1e-14)


@pytest.mark.parametrize("target", [THREE_SPHERES, SPHERE_TWO_POINTS, MIXED])
def test_features_of_many_views_at_once_match_the_oracles(target, record_error):
    """features_from_centers on (k, n, 3) centres (one call per entity for all k views, as
    plots and report.html sample a plan) against the oracles view by view."""
    rng = np.random.default_rng(3)
    poses = [Pose(Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix(), rng.normal(0, 1, 3))
             for _ in range(7)]
    C = np.array([camera_coordinates(p, target.centers) for p in poses])
    S = features_from_centers(target, C)
    assert S.shape == (len(poses), target.feature_size)
    err = max(np.abs(S[k] - oracle_features(target, C[k])).max() for k in range(len(poses)))
    record_error("stacked features of many views vs oracles (abs)", err)
    assert err < 1e-12
    C[4, -1, 2] = -1.0  # the last entity behind the camera in one view: named
    with pytest.raises(ValueError, match=re.escape(f"not in front of the camera: {target.labels[-1]}")):
        features_from_centers(target, C)


def test_feature_slices_follow_entity_order():
    assert MIXED.labels == ["sphere[0]", "sphere[1]", "point[0]", "point[1]", "point[2]"]
    assert MIXED.feature_slices() == [slice(0, 3), slice(3, 6), slice(6, 8), slice(8, 10), slice(10, 12)]
    assert MIXED.feature_size == 12 and np.array_equal(MIXED.radii, [1.5, 2.0, 0, 0, 0])


def test_rank_three_spheres_and_sphere_with_two_points_ok():
    for target in (THREE_SPHERES, SPHERE_TWO_POINTS):
        for pose in (Pose.identity(), OFF_POSE):
            assert check_target_rank(target, pose) == 6
    four_points = Target(points=[Point([1, 1, 10]), Point([-1, 1, 10]), Point([1, -1, 10]), Point([-1, -1, 11])])
    assert check_target_rank(four_points, Pose.identity()) == 6


@pytest.mark.parametrize(
    "target",
    [
        Target([Sphere([-5, 0, 20], 2), Sphere([5, 0, 20], 2)]),
        Target([Sphere([0, 0, 20], 3)], [Point([6, 4, 20])]),
        Target([Sphere([0, 0, 20], 3)]),
        Target(points=[Point([1, 1, 10]), Point([-1, 1, 10]), Point([1, -1, 10])]),
        Target(),
    ],
)
def test_rank_too_few_entities_rejected(target):
    with pytest.raises(ValueError, match="cannot constrain 6 degrees of freedom"):
        check_target_rank(target, Pose.identity())


@pytest.mark.parametrize(
    "target",
    [
        # three sphere centres on one line: rotation about that line is invisible
        Target([Sphere([-5, 0, 20], 2), Sphere([0, 1, 22], 2), Sphere([5, 2, 24], 2)]),
        # a sphere and two points on one line through its centre
        Target([Sphere([0, 0, 20], 3)], [Point([6, 4, 22]), Point([-6, -4, 18])]),
        # four collinear points
        Target(points=[Point([0, 0, 10]), Point([1, 1, 11]), Point([2, 2, 12]), Point([-1, -1, 9])]),
    ],
)
def test_rank_collinear_configurations_rejected(target):
    for pose in (Pose.identity(), OFF_POSE):
        with pytest.raises(ValueError, match=r"constrains only [0-5] of 6 degrees of freedom.*collinear"):
            check_target_rank(target, pose)


def test_entities_behind_the_camera_are_named():
    target = Target([Sphere([0, 0, 20], 3), Sphere([0, 0, 2], 3)], [Point([1, 1, -1])])
    with pytest.raises(ValueError, match=r"not in front of the camera: sphere\[1\], point\[0\]"):
        features_at(target, Pose.identity())
    with pytest.raises(ValueError, match=r"not in front of the camera: sphere\[1\], point\[0\]"):
        interaction_at(target, Pose.identity())


def test_invalid_entities_rejected():
    with pytest.raises(ValueError, match="sphere radius must be > 0"):
        Sphere([0, 0, 10], 0.0)
    with pytest.raises(ValueError, match="sphere radius must be > 0"):
        Sphere([0, 0, 10], np.nan)
    with pytest.raises(ValueError, match="sphere centre must be 3 finite numbers"):
        Sphere([0, 0], 1.0)
    with pytest.raises(ValueError, match="point must be 3 finite numbers"):
        Point([0, np.inf, 1])
