"""Issue #10: obstacles must not hide the target, and the route search.

Every check here is against tests/visibility_oracle.py (numpy/scipy, no vsplan):

* on the §4.1 scene (scenarios/paper_sphere_points_obstacle.yaml) the returned plan keeps every
  line of sight clear -- segments from the planned camera centre to the two points and to
  samples of the sphere's visible cap (down to its limb) miss the box by a slab test at 201
  values of w -- and the same plan with ``planner.visibility = false`` is blocked for part of
  the path (so the constraint does real work); the executed path is re-checked the same way;
* the planner's separating-plane rows, maximised over the plane, give the exact distance
  between a viewing cone and a box / ball (a convex program over one point of each set, SciPy
  SLSQP) on random configurations, and never certify a cone that meets the obstacle;
  ``constraints.sight_clearance`` agrees with the same distance;
* the multi-start route search on §4.1 is at least as good as the best of 20 random starts.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import plan_oracle as po
import visibility_oracle as vo
from vsplan import constraints as cons
from vsplan import planner
from vsplan.path import PathShape
from vsplan.scenario import load_scenario

SCENE = Path(__file__).resolve().parents[1] / "scenarios" / "paper_sphere_points_obstacle.yaml"
N_W = 201  # w values checked by the oracle (>= 100)


# --- the oracle's view of a path -------------------------------------------------------------------

def _sight_report(centres, targets, radii, obstacle) -> dict:
    """Lines of sight from camera centres (n, 3) to every entity, against a box (one frame).

    blocked[k]: some segment from centres[k] to a sampled target point meets the box (slab
    test); clearance[k]: min over those segments of the box's signed distance (oracle).
    """
    c, size, R = obstacle.center, obstacle.size, obstacle.R
    blocked, clearance, entity = [], [], []
    for t in np.atleast_2d(centres):
        pts = [vo.visible_cap_points(t, o, r) for o, r in zip(targets, radii)]
        owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(pts)])
        P = np.vstack(pts)
        hit = vo.segments_hit_box(t, P, c, size, R)
        blocked.append(bool(hit.any()))
        entity.append(sorted(set(owner[hit].tolist())))
        # Dense in s over all segments at once, then the exact minimum on the candidates: the
        # three worst on the grid and the worst hitting one (a graze can fall between s values).
        s = np.linspace(0.0, 1.0, 101)
        X = t + s[None, :, None] * (P[:, None, :] - t)
        d = vo.box_signed_distance(X.reshape(-1, 3), c, size, R).reshape(len(P), len(s)).min(axis=1)
        cand = set(np.argsort(d)[:3].tolist())
        if hit.any():
            cand.add(int(np.flatnonzero(hit)[np.argmin(d[hit])]))
        clearance.append(min(vo.segment_clearance(t, P[k], lambda X: vo.box_signed_distance(X, c, size, R))
                             for k in cand))
    blocked, clearance = np.array(blocked), np.array(clearance)
    # The two oracles on the same segments agree: a hit <=> a non-positive signed distance.
    assert np.all(clearance[blocked] <= 1e-9) and np.all(blocked[clearance < -1e-9])
    return {"blocked": blocked, "clearance": clearance, "entities": entity}


def _plan_report(plan) -> dict:
    """The oracle's report of a plan at N_W values of w (all in F°)."""
    prob = plan.problem
    ws = np.linspace(0.0, 1.0, N_W)
    centres = np.array([plan.pose(w).t for w in ws])
    rep = _sight_report(centres, prob.target.centers, prob.target.radii, prob.obstacles[0])
    rep["w"] = ws
    rep["fraction_blocked"] = float(rep["blocked"].mean())
    return rep


def _with(scenario, **planner_options):
    return replace(scenario, planner=replace(scenario.planner, **planner_options))


@pytest.fixture(scope="module")
def scene():
    return load_scenario(SCENE)


@pytest.fixture(scope="module")
def plans(scene):
    """§4.1 plans: default multi-start with the constraint on / off, and from the straight
    line only (n_starts=1) on / off, with timings."""
    out = {}
    for key, vis, n in (("on", True, None), ("off", False, None),
                        ("on_1", True, 1), ("off_1", False, 1)):
        t0 = time.perf_counter()
        plan = planner.plan_scenario(_with(scene, visibility=vis), n_starts=n)
        out[key] = (plan, time.perf_counter() - t0)
    return out


def test_plan_keeps_every_line_of_sight_clear(plans, scene, record_error):
    plan, elapsed = plans["on"]
    assert plan.success, plan.message
    assert scene.planner.visibility and plan.starts["candidates"] == scene.planner.starts
    # the screening ran until SCREEN_AGREE starts agreed (or every start ran)
    assert min(planner.SCREEN_AGREE, scene.planner.starts) <= plan.starts["tried"] <= scene.planner.starts
    rep = _plan_report(plan)
    assert not rep["blocked"].any(), f"blocked at w = {rep['w'][rep['blocked']]}"
    # The margin holds on the oracle's clearance too (the camera centre is the apex of every
    # sight line, so this also bounds the collision clearance).
    assert rep["clearance"].min() >= scene.planner.margins.visibility - 1e-6
    # The plan's own report (sight_clearance on the dense grid) may only be more pessimistic
    # than rays to samples, and by little: the samples cover the cone up to ~ r (1 - cos 22.5°).
    gap = rep["clearance"].min() - plan.min_margin["visibility"]
    record_error("visibility: oracle ray clearance - plan report (length)", abs(gap))
    assert -1e-6 <= gap <= 0.3
    print(f"\n§4.1 visibility on: objective {plan.objective:.4f}, min line-of-sight clearance "
          f"{rep['clearance'].min():.3f} mm (plan report {plan.min_margin['visibility']:.3f}), "
          f"blocked {rep['fraction_blocked']:.0%}, starts {plan.starts}, {elapsed:.1f} s")


def test_straight_line_start_on_is_clear_off_is_blocked(plans):
    """Same single start, same NLP: only the visibility rows differ, and they clear the view."""
    on, off = plans["on_1"][0], plans["off_1"][0]
    assert on.success and off.success, (on.message, off.message)
    r_on, r_off = _plan_report(on), _plan_report(off)
    assert not r_on["blocked"].any()
    assert r_off["fraction_blocked"] >= 0.1, r_off["fraction_blocked"]
    assert r_off["clearance"].min() < 0
    assert "visibility" not in off.min_margin  # switched off: no rows, as in the paper
    ws = r_off["w"][r_off["blocked"]]
    print(f"\n§4.1 straight-line start: on objective {on.objective:.4f} clearance "
          f"{r_on['clearance'].min():.3f}; off objective {off.objective:.4f} clearance "
          f"{r_off['clearance'].min():.3f}, blocked {r_off['fraction_blocked']:.0%} "
          f"(w {ws.min():.3f}..{ws.max():.3f})")


def test_default_plan_without_visibility(plans):
    """The default route search without the constraint (as in the paper), measured. It is
    not asserted to be blocked: which route it returns depends on the route search (measured
    when written: under the box, blocked for 58 % of the path); the straight-line-start test
    above is the deterministic evidence that the constraint does real work."""
    plan, elapsed = plans["off"]
    assert plan.success, plan.message
    rep = _plan_report(plan)
    hidden = sorted({e for ents in rep["entities"] for e in ents})
    print(f"\n§4.1 visibility off: objective {plan.objective:.4f}, min line-of-sight clearance "
          f"{rep['clearance'].min():.3f}, blocked {rep['fraction_blocked']:.0%} (entities "
          f"{hidden}), starts {plan.starts}, {elapsed:.1f} s")


def test_relaxing_visibility_does_not_worsen_the_route(plans):
    """Dropping constraints cannot make the best plan worse: the visibility-on plan is a
    feasible point of the visibility-off problem, so a route search keeping the best feasible
    plan must return an objective at most as large. Exactly so for one fixed NLP (uniform);
    the adaptive transcription holds different (w, row) pairs for the two problems and solves
    the semi-infinite problem to rel 1e-4 (tests/test_transcription.py), hence that slack."""
    on, off = plans["on"][0], plans["off"][0]
    rel = 1e-4 if on.transcription.get("mode") == "adaptive" else 1e-6 / abs(on.objective)
    assert off.objective <= on.objective * (1 + rel), (off.objective, on.objective)


def test_executed_path_keeps_every_line_of_sight_clear(plans, scene):
    """Track the plan in the true scene: the oracle re-checks the world-frame camera centres."""
    from vsplan.servo import desired_features, track_plan

    plan = plans["on"][0]
    run = track_plan(scene, plan, desired_features(scene, rng_or_seed=0), rng_or_seed=1)
    assert run.success, run.reason
    k = np.unique(np.linspace(0, run.steps - 1, 400).astype(int))
    rep = _sight_report(run.tvec[k], scene.target.centers, scene.target.radii, scene.obstacles[0])
    assert not rep["blocked"].any()
    assert rep["clearance"].min() > 0
    # The execution check reports the same kind, positive.
    assert run.min_margin().get("visibility", np.inf) > 0
    print(f"\n§4.1 executed: {run.steps} steps, min line-of-sight clearance {rep['clearance'].min():.3f}")


# --- separating planes and sight_clearance vs the exact distance ----------------------------------

def _random_configs(n: int, seed: int):
    """(apex, centre, radius, obstacle) with the obstacle placed near the line of sight, so that
    roughly half meet the cone; a third of the targets are points (radius 0)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        centre = rng.uniform(-10, 10, 3)
        radius = 0.0 if k % 3 == 0 else rng.uniform(0.5, 3.0)
        d = rng.normal(size=3)
        apex = centre + rng.uniform(12, 30) * d / np.linalg.norm(d)
        mid = apex + rng.uniform(0.15, 0.85) * (centre - apex) + rng.normal(scale=3.0, size=3)
        if k % 2 == 0:
            R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
            out.append((apex, centre, radius, ("box", mid, rng.uniform(1, 6, 3), R)))
        else:
            out.append((apex, centre, radius, ("ball", mid, rng.uniform(0.5, 3.0))))
    return out


def _structure(kind: str) -> planner.Structure:
    return planner.Structure(
        n_spheres=1, n_points=0, boxes=int(kind == "box"), balls=int(kind == "ball"),
        shape=PathShape(2, 2), collocation=1, objective="none", point_occlusion="cone",
        visibility=True, solver="ipopt", max_iter=200, max_cpu_time=10.0)


class _PlaneProgram:
    """max sight over the planner's separating plane (n, b) of one (entity, obstacle) pair.

    The constraints are the planner's own visibility rows (planner._margins with the plane as
    the last separator column); only `sight` is turned from a parameter into the objective.
    The program is convex (linear rows and |n| <= 1), so IPOPT finds its global maximum.
    """

    def __init__(self, kind: str):
        st = _structure(kind)
        self.params = planner._Params(st)
        names = [name for name, _ in self.params.layout]
        offsets = np.cumsum([0] + [r * c for _, (r, c) in self.params.layout])
        rows = planner._report_rows(st)
        # The visibility row's requirement (the last row) is the variable.
        self.i_sight = int(offsets[names.index("req")]) + len(rows) - 1
        assert rows[-1].kind == "visibility"
        t, z, p = ca.SX.sym("t", 3), ca.SX.sym("z", 5), ca.SX.sym("p", self.params.size)
        p_s = ca.vertcat(p[:self.i_sight], z[4], p[self.i_sight + 1:])
        S = ca.horzcat(ca.DM.zeros(4, planner.n_separators(st) - 1), z[:4])
        g, _, rows = planner._margins(st, ca.SX.eye(3), t, self.params.unpack(p_s), S=S)
        n_vis = 3 + (8 if kind == "box" else 1)  # apex, ball, obstacle (8 vertices | 1), |n| <= 1
        assert sum(r.kind == "visibility" for r in rows) == 1
        g = g[g.numel() - n_vis:]
        self.solver = ca.nlpsol("sep", "ipopt", {"x": z, "p": ca.vertcat(t, p), "f": -z[4], "g": g},
                                {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-10}})
        self.kind = kind

    def value(self, apex, centre, radius, obstacle) -> float:
        values = {name: np.zeros((r, c)) for name, (r, c) in self.params.layout}
        values.update(centers=np.reshape(centre, (3, 1)), radii=[[radius]])
        if self.kind == "box":
            _, c, size, R = obstacle
            values["box_vertices"] = cons.box_vertices(c, size, R).T
        else:
            _, c, rb = obstacle
            values["balls"] = np.reshape([*c, rb], (4, 1))
        pvec = self.params.pack(values)
        n0 = 0.5 * (apex + centre) - np.asarray(obstacle[1])
        n0 /= np.linalg.norm(n0)
        sol = self.solver(x0=np.array([*n0, 0.0, -50.0]), p=np.concatenate([apex, pvec]),
                          lbg=0.0, ubg=np.inf)
        assert self.solver.stats()["success"], self.solver.stats()["return_status"]
        return float(sol["x"][4])


@pytest.fixture(scope="module")
def plane_programs():
    return {"box": _PlaneProgram("box"), "ball": _PlaneProgram("ball")}


@pytest.fixture(scope="module")
def sight_fns():
    """sight_clearance as casadi Functions of (apex, centre, radius, obstacle numbers); for a
    box its form in the box frame (box_sight_clearance, the planner's report; the generic one
    is held against brute force in tests/test_constraints.py)."""
    a, c, r = ca.SX.sym("a", 3), ca.SX.sym("c", 3), ca.SX.sym("r")
    o, half, Rm, rb = ca.SX.sym("o", 3), ca.SX.sym("h", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("rb")
    box = cons.box_sight_clearance(a, c, r, o, half, Rm)
    ball = cons.sight_clearance(a, c, r, lambda x: cons.ball_distance(x, o, rb))
    return {"box": ca.Function("sb", [a, c, r, o, half, Rm], [box]),
            "ball": ca.Function("sl", [a, c, r, o, rb], [ball])}


def _brute_meets(apex, centre, radius, obstacle) -> bool:
    """Some sampled point of the cone lies in the obstacle (a sufficient test of meeting)."""
    X = vo.cone_samples(apex, centre, radius)
    if obstacle[0] == "box":
        return bool((vo.box_signed_distance(X, *obstacle[1:]) <= 0).any())
    return bool((vo.ball_signed_distance(X, *obstacle[1:]) <= 0).any())


@pytest.fixture(scope="module")
def configs():
    """Random configurations with the oracle's exact distance and brute-force meeting test."""
    out = []
    for apex, centre, radius, ob in _random_configs(240, seed=10):
        out.append((apex, centre, radius, ob, vo.cone_obstacle_distance(apex, centre, radius, ob),
                    _brute_meets(apex, centre, radius, ob)))
    return out


def test_oracles_agree_with_each_other(configs):
    """The two oracles are consistent: a sampled cone point inside <=> distance ~ 0 (apart from
    configurations closer than the sampling can resolve), and the mix has both cases."""
    meet = np.array([m for *_, m in configs])
    dist = np.array([d for *_, d, _ in configs])
    assert np.all(dist[meet] < 1e-5)
    assert np.all(~meet[dist > 0.1])
    assert 0.25 < meet.mean() < 0.75, meet.mean()


def test_separating_plane_rows_give_the_exact_distance(configs, plane_programs, record_error):
    worst = {"box": 0.0, "ball": 0.0}
    for apex, centre, radius, ob, dist, meets in configs:
        value = plane_programs[ob[0]].value(apex, centre, radius, ob)
        if meets or dist < 1e-6:
            # No false "clear": no plane certifies any margin >= 0 for a cone meeting the obstacle.
            assert value <= 1e-6, (ob[0], value)
        else:
            assert value == pytest.approx(dist, abs=1e-5), (ob[0], value, dist)
            worst[ob[0]] = max(worst[ob[0]], abs(value - dist))
    for kind, err in worst.items():
        record_error(f"visibility: separating-plane max vs exact cone/{kind} distance (length)", err)


def _worst_against_exact(configs, value_of) -> float:
    """value_of(apex, centre, radius, obstacle) on every configuration against the exact
    distance: at most 1e-6 where the cone meets the obstacle, equal (1e-6) elsewhere; returns
    the largest gap."""
    worst = 0.0
    for apex, centre, radius, ob, dist, meets in configs:
        value = value_of(apex, centre, radius, ob)
        if meets or dist < 1e-6:
            assert value <= 1e-6, value
        else:
            assert value == pytest.approx(dist, abs=1e-6), (ob[0], value, dist)
            worst = max(worst, abs(value - dist))
    return worst


def test_sight_clearance_is_the_exact_distance(configs, sight_fns, record_error):
    def value(apex, centre, radius, ob):
        if ob[0] == "box":
            _, c, size, R = ob
            return float(sight_fns["box"](apex, centre, radius, c, 0.5 * size, R))
        _, c, rb = ob
        return float(sight_fns["ball"](apex, centre, radius, c, rb))

    record_error("visibility: sight_clearance vs exact cone distance (length)",
                 _worst_against_exact(configs, value))


def test_dense_oracle_cone_distance_is_the_exact_distance(configs, record_error):
    """plan_oracle.hull_distance (the vectorised cone/obstacle distance of its dense check of
    planned paths) against the convex program of visibility_oracle, on the same configurations;
    negative or zero exactly where the cone meets the obstacle."""
    def value(apex, centre, radius, ob):
        obstacle = (SimpleNamespace(kind="box", center=ob[1], size=ob[2], R=ob[3]) if ob[0] == "box"
                    else SimpleNamespace(kind="sphere", center=ob[1], radius=ob[2]))
        return float(po.hull_distance(po.obstacle_signed_distance(obstacle), apex, centre, radius)[0])

    record_error("visibility: plan_oracle.hull_distance vs exact cone distance (length)",
                 _worst_against_exact(configs, value))


def test_dense_oracle_of_planned_paths_covers_the_obstacle(plans, scene, record_error):
    """plan_oracle.plan_shortfall on §4.1 (10,001 w): the plan keeps every margin, collision
    and visibility against the box included, and its cone clearance is at most the clearance
    of this file's sight lines to sampled cap points (the cone holds those segments); the
    straight line through the box does not keep them, nor does the straight-line-start plan
    made without the visibility constraint (blocked by the slab test above)."""
    plan = plans["on"][0]
    got = po.plan_shortfall(scene, plan, planner.END_RAMP)
    assert set(got) == {"depth", "fov", "occlusion", "collision", "visibility"}
    for kind, v in got.items():
        record_error(f"plan_oracle on §4.1: {kind} below its requirement", max(-v, 0.0))
        assert v >= -1e-6, (kind, v)
    need = scene.planner.margins.visibility
    assert got["visibility"] + need <= _plan_report(plan)["clearance"].min() + 1e-9
    line = po.plan_shortfall(scene, plan, planner.END_RAMP, x=np.zeros_like(plan.x))
    assert line["visibility"] < -1.0 and line["collision"] < -1.0, line
    off = plans["off_1"][0]
    assert po.plan_shortfall(scene, off, planner.END_RAMP)["visibility"] + need <= \
        _plan_report(off)["clearance"].min() + 1e-9 < 0
    assert "visibility" not in po.plan_shortfall(_with(scene, visibility=False), off,
                                                 planner.END_RAMP)


# --- route search ---------------------------------------------------------------------------------

def _random_start(rng, shape: PathShape, t_f) -> np.ndarray:
    """A random route: a detour b_0 of random direction and amplitude across the line to F*,
    smaller higher-order terms, and small rotation coefficients (Cayley units)."""
    axis = t_f / np.linalg.norm(t_f)
    d = rng.normal(size=3)
    d -= (d @ axis) * axis
    x = np.zeros(shape.size)
    na = 3 * shape.n_rot
    x[:na] = rng.normal(scale=0.1, size=na)
    x[na:na + 3] = rng.uniform(0.0, 2.5) * d / np.linalg.norm(d)
    x[na + 3:] = rng.normal(scale=0.5, size=shape.size - na - 3)
    return x


def test_multistart_is_as_good_as_20_random_starts(scene):
    """Multi-start (default starts, full pipeline) vs 20 random routes, each solved alone by the
    same NLP on the same grid (planner._solve_start, collocation 25). A random start counts
    when it converges, whether or not it would pass the dense check: a stricter comparison.
    Uniform transcription, so that the multi-start and the random starts solve the same NLP."""
    sc = _with(scene, collocation=25, transcription="uniform")
    t0 = time.perf_counter()
    best = planner.plan_scenario(sc)
    t_multi = time.perf_counter() - t0
    assert best.success, best.message

    problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
    st = planner._structure(problem)
    values = planner._param_values(problem, st)
    built = planner.build(st)
    pvec = built.params.pack(values)
    rng = np.random.default_rng(2024)
    objectives, t0 = [], time.perf_counter()
    for _ in range(20):
        a = planner._solve_start(built, pvec, values, _random_start(rng, st.shape, problem.end.t))
        if a.solver_success and a.min_slack >= -1e-6:
            objectives.append(a.objective)
    t_random = time.perf_counter() - t0
    assert len(objectives) >= 10, f"only {len(objectives)} of 20 random starts converged"
    assert best.objective <= min(objectives) + 1e-6, (best.objective, min(objectives))
    assert t_multi < 60.0
    print(f"\n§4.1 (collocation 25) multi-start: objective {best.objective:.4f} (grid "
          f"{best.collocation}), starts {best.starts}, {t_multi:.1f} s; 20 random starts: "
          f"{len(objectives)} converged, best {min(objectives):.4f}, median "
          f"{np.median(objectives):.4f}, worst {max(objectives):.4f}, {t_random:.1f} s")
