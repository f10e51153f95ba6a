"""The path-planning NLP: transcription on collocation points, solving, dense check (paper §3.2-3.3).

Formulation lives in ``constraints.py`` (what each margin is) and ``path.py`` (the path); this
module places the margins on a grid of collocation points, calls the solver (IPOPT or
CasADi's sqpmethod), re-checks the solution on a dense grid and refines until it holds.

Everything numeric about a scenario enters the NLP as a parameter vector, so one problem
structure (numbers of entities/obstacles, degrees, N, options) is built once and reused.
"""

from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager, nullcontext
import ctypes
from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from . import constraints as cons, stopping
from .camera import frustum_planes_expr
from .geometry import (Pose, camera_from_parent, cayley_from_matrix, matrix_from_cayley,
                       relative, rotation_angle)
from .path import (PathShape, Pivot, cayley_at, geodesic_pivot, length_objective, pose_at,
                   translation_at)
from .scenario import BoxObstacle, PlannerConfig, Scenario, SphereObstacle
from .target import Point, Sphere, Target, stacked_feature_expr
from . import joint_path, transcription
from .joint_path import JointShape
from .transcription import Selection
from .vectorized import Vectorized, vectorize

# The NLP asks for this much more than each required margin so that the dense check can ask
# for the margin itself: a plan feasible at collocation points dips between them (docs/design.md §7).
NLP_MARGIN_INFLATION = 1.05
# Near an end pose whose margin is below the requirement (or below the inflated requirement),
# the requirement ramps linearly from the end's own value to the full value over this much of w.
END_RAMP = 0.1
# Turns at least this large also try the other way round (2 pi - theta about -u) as a route.
BOTH_WAYS_DEG = 150.0
# Turns at least this large also start from an orbit round the target (``orbit_guess``).
ORBIT_GUESS_DEG = 90.0
BORDERS = ("left", "right", "top", "bottom")
# Phase 1 minimises e + this times the length objective (e: the worst scaled violation).
ELASTIC_LENGTH_WEIGHT = 1e-3


# --- the problem in the planning frame F° -------------------------------------------------------

@dataclass(frozen=True)
class Problem:
    """One planning problem in the initial camera frame F° (all numbers, no symbols)."""

    target: Target  # entities with centres in F°
    end: Pose  # F* in F°
    K: np.ndarray  # believed intrinsics (planning uses K_estimated)
    width: int
    height: int
    obstacles: tuple = ()  # in F°
    config: PlannerConfig = PlannerConfig()
    robot: joint_path.ArmProblem | None = None  # plan joint polynomials (docs/design.md §17)


def _obstacle_in(pose: Pose, ob):
    """An obstacle given in the parent frame of pose, expressed in the camera frame of pose."""
    c = camera_from_parent(pose, ob.center)
    if ob.kind == "box":
        return BoxObstacle(c, np.asarray(ob.size, float), pose.R.T @ np.asarray(ob.R, float))
    return SphereObstacle(c, float(ob.radius))


def problem_from_scenario(scenario: Scenario, initial: Pose, desired: Pose, K=None) -> Problem:
    """The planning problem in the frame of camera pose `initial`, with `desired` as the end.

    initial, desired: (estimated) camera poses F°, F* in the world. K defaults to K_estimated;
    with initial = identity and K = the true K the problem is the true scene in the world
    frame, which is how executed trajectories are checked (``pose_margins``).
    """
    tgt = scenario.target
    C = camera_from_parent(initial, tgt.centers)
    ns = len(tgt.spheres)
    target = Target(
        [Sphere(C[i], s.radius) for i, s in enumerate(tgt.spheres)],
        [Point(C[ns + j]) for j in range(len(tgt.points))],
    )
    cam = scenario.camera
    return Problem(
        target=target,
        end=relative(initial, desired),
        K=np.asarray(cam.K_estimated if K is None else K, float),
        width=cam.width,
        height=cam.height,
        obstacles=tuple(_obstacle_in(initial, ob) for ob in scenario.obstacles),
        config=scenario.planner,
    )


# --- margins of one camera pose ------------------------------------------------------------------

@dataclass(frozen=True)
class Row:
    """One reported margin: kind, name (with its entities), unit."""

    kind: str
    name: str
    unit: str


@dataclass(frozen=True)
class Structure:
    """What fixes the shape of the NLP; scenario numbers are parameters."""

    n_spheres: int
    n_points: int
    boxes: int
    balls: int
    shape: PathShape | JointShape  # JointShape: the camera pose by FK of joint polynomials
    collocation: int
    objective: str
    point_occlusion: str
    visibility: bool
    solver: str
    max_iter: int
    max_cpu_time: float
    # Phase 1 (``_phase_one``): one more variable e lowers every relaxable requirement by
    # e times its scale (parameter "relax") and the objective is e.
    elastic: bool = False

    @property
    def n_path(self) -> int:
        """Decision variables shared by all points: the path coefficients (and e, elastic)."""
        return self.shape.size + int(self.elastic)

    @property
    def n_rows(self) -> int:
        """Number of report rows (``_margins``; the order of its loops)."""
        n = self.n_spheres + self.n_points
        pairs = n * (n - 1) // 2
        if self.point_occlusion == "off":
            pairs -= self.n_spheres * self.n_points
        return (5 * n + pairs + self.n_spheres + self.balls + self.boxes
                + (n * (self.boxes + self.balls) if self.visibility else 0)
                + (len(joint_path.row_names(self.shape)) if isinstance(self.shape, JointShape)
                   else 0))


def _structure(problem: Problem, collocation: int | None = None, solver: str | None = None) -> Structure:
    cfg = problem.config
    return Structure(
        n_spheres=len(problem.target.spheres),
        n_points=len(problem.target.points),
        boxes=sum(ob.kind == "box" for ob in problem.obstacles),
        balls=sum(ob.kind != "box" for ob in problem.obstacles),
        shape=(PathShape(cfg.degree_rotation, cfg.degree_translation) if problem.robot is None
               else problem.robot.shape),
        collocation=int(collocation or cfg.collocation),
        objective=cfg.objective,
        point_occlusion=cfg.point_occlusion,
        visibility=bool(cfg.visibility) and bool(problem.obstacles),
        solver=solver or cfg.solver,
        max_iter=cfg.max_iter,
        max_cpu_time=cfg.max_cpu_time,
    )


class _Params:
    """Named slices of the parameter vector; the same layout packs numbers and symbols."""

    def __init__(self, st: Structure):
        n = st.n_spheres + st.n_points
        self.layout = [
            ("q_f", (3, 1)), ("t_f", (3, 1)), ("length", (1, 1)),
            ("centers", (3, n)), ("radii", (n, 1)),
            ("K", (3, 3)), ("image", (2, 1)),
            ("balls", (4, st.balls)),
            ("box_vertices", (3, 8 * st.boxes)), ("box_frames", (15, st.boxes)),
            ("pivot", (3, 3)), ("q_0", (3, 1)),
            # NLP requirement of each report row in its unit: inside, at w = 0 and at w = 1.
            ("req", (st.n_rows, 1)), ("req_start", (st.n_rows, 1)), ("req_end", (st.n_rows, 1)),
            ("relax", (st.n_rows, 1)),  # phase 1: scale of each row's violation (0: hard)
        ] + (joint_path.layout(st.shape) if isinstance(st.shape, JointShape) else [])
        self.size = sum(r * c for _, (r, c) in self.layout)

    def unpack(self, p) -> dict:
        out, i = {}, 0
        for name, (r, c) in self.layout:
            out[name] = ca.reshape(p[i:i + r * c], r, c)
            i += r * c
        return out

    def pack(self, values: dict) -> np.ndarray:
        # CasADi reshapes column-major, so matrices are flattened in Fortran order.
        return np.concatenate(
            [np.asarray(values[name], float).reshape(r, c).ravel(order="F")
             for name, (r, c) in self.layout]
        )


def _param_values(problem: Problem, st: Structure, pivot: Pivot | None = None,
                  ends: np.ndarray | None = None, route: int = 0, rows: tuple | None = None) -> dict:
    """Numbers of the parameter vector. pivot: of the path (default: halfway along the short
    turn); ends: report margins (n_rows, 2) at w = 0, 1, which cap the NLP requirement there
    (``end_requirements``); route: a joint path's end q* (``ArmProblem.q_ends``); rows: the
    structure's report rows when the caller has them (else built by ``_report_rows``)."""
    cfg = problem.config
    end = problem.end
    pivot = pivot or geodesic_pivot(end.R)
    boxes = [ob for ob in problem.obstacles if ob.kind == "box"]
    balls = [ob for ob in problem.obstacles if ob.kind != "box"]
    length = max(float(np.linalg.norm(end.t)), 1e-9 + float(np.max(np.abs(problem.target.centers))))
    req = NLP_MARGIN_INFLATION * required_margins(rows or _report_rows(st), cfg.margins)
    req_start, req_end = (req, req) if ends is None else (np.minimum(req, ends[:, 0]),
                                                          np.minimum(req, ends[:, 1]))
    return {
        "q_f": pivot.q_f, "t_f": end.t, "length": length,
        "centers": problem.target.centers.T, "radii": problem.target.radii,
        "K": problem.K, "image": [problem.width, problem.height],
        "pivot": pivot.R, "q_0": pivot.q_0,
        "req": req, "req_start": req_start, "req_end": req_end, "relax": np.zeros(st.n_rows),
        "balls": np.array([[*b.center, b.radius] for b in balls]).T.reshape(4, len(balls)),
        "box_vertices": np.hstack([cons.box_vertices(b.center, b.size, b.R).T for b in boxes])
        if boxes else np.zeros((3, 0)),
        "box_frames": np.array(
            [[*b.center, *(0.5 * np.asarray(b.size)), *np.asarray(b.R).reshape(-1, order="F")]
             for b in boxes]).T.reshape(15, len(boxes)),
        **(problem.robot.values(route) if isinstance(st.shape, JointShape) else {}),
    }


def n_separators(st: Structure) -> int:
    """Separating planes per collocation point: one per box (collision) and, with the
    visibility constraint, one per (entity, obstacle) pair."""
    n = st.n_spheres + st.n_points
    return st.boxes + (n * (st.boxes + st.balls) if st.visibility else 0)


def _labels(st: Structure) -> list[str]:
    return [f"sphere[{i}]" for i in range(st.n_spheres)] + [f"point[{j}]" for j in range(st.n_points)]


def _margins(st: Structure, R, t, P: dict, S=None, req=None, layout: list | None = None,
             extra: tuple = (), sights: list | None = None):
    """(nlp margins, report margins, rows) of the camera pose (R, t) in F°.

    S: separating-plane variables (4, boxes) [normal; offset] of this collocation point.
    req: the NLP's requirement of each report row (default P["req"]), in the row's unit.
    layout: if a list, gets (first, stop, separator column or -1) of each report row's NLP rows.
    Report margins are in the units of docs/design.md §5 and aligned with ``rows``; each NLP
    margin is >= 0 iff its report margin is >= its requirement in req.
    extra: (Row, report margin, nlp(requirement)) rows added last (a joint path's rows).
    sights: if a list, each visibility row's report margin is left 0 and (row index, clearance
    function, its arguments) is appended instead (``_pose_margins_vectorized`` evaluates each
    clearance function once for all pairs).
    """
    req = P["req"] if req is None else req
    labels = _labels(st)
    n = len(labels)
    C = [ca.mtimes(R.T, P["centers"][:, i] - t) for i in range(n)]
    r = [P["radii"][i] for i in range(n)]
    g, rep, rows = [], [], []
    cone_deg = _as_function(cons.cone_separation_deg, (3, 1, 3, 1))
    cone_nlp = _as_function(cons.cone_margin_nlp, (3, 1, 3, 1, 1))

    size = [0]  # NLP rows so far

    def add(row, report, nlp=None, sep=-1):
        """One report row and the NLP rows nlp(requirement) that enforce it."""
        k = len(rows)
        rows.append(row)
        rep.append(report)
        if nlp is not None:
            g.append(nlp(req[k]))
            if layout is not None:
                layout.append((size[0], size[0] + int(g[-1].numel()), sep))
            size[0] += int(g[-1].numel())

    for i, lab in enumerate(labels):
        d = cons.depth_margin(C[i], r[i])
        add(Row("depth", f"depth {lab}", "length"), d, lambda q, d=d: d - q)
    for i, lab in enumerate(labels):
        k = len(rows)
        normals = frustum_planes_expr(P["K"], P["image"][0], P["image"][1], req[k:k + 4])
        fov = cons.fov_margins_nlp(C[i], r[i], normals)
        px = cons.image_margins_px_expr(P["K"], P["image"][0], P["image"][1], C[i], r[i])
        for b, side in enumerate(BORDERS):
            add(Row("fov", f"fov {lab} {side}", "px"), px[b], lambda q, b=b, fov=fov: fov[b])
    for i in range(n):
        for j in range(i + 1, n):
            mixed = (i < st.n_spheres) != (j < st.n_spheres)
            name = f"occlusion {labels[i]}/{labels[j]}"
            if mixed and st.point_occlusion == "off":
                continue
            if mixed and st.point_occlusion == "paper":
                # Eq (19) as printed, in the camera frame; i is the sphere (spheres come first).
                form = cons.paper_point_occlusion(C[i], C[j]) / ca.dot(C[i], C[i])
                add(Row("occlusion_eq19", name + " (eq 19)", "1"), form, lambda q, f=form: f - q)
                continue
            add(Row("occlusion", name, "deg"), cone_deg(C[i], r[i], C[j], r[j]),
                lambda q, i=i, j=j: cone_nlp(C[i], r[i], C[j], r[j], q * ca.pi / 180))
    for i in range(st.n_spheres):
        d = ca.norm_2(C[i]) - r[i]  # the camera centre is the origin
        add(Row("collision", f"collision camera/{labels[i]}", "length"), d, lambda q, d=d: d - q)
    for k in range(st.balls):
        d = cons.ball_distance(t, P["balls"][:3, k], P["balls"][3, k])
        add(Row("collision", f"collision camera/obstacle ball[{k}]", "length"), d,
            lambda q, d=d: d - q)
    boxes = [_box(P, k) for k in range(st.boxes)]
    for k, (frame, V, dist) in enumerate(boxes):
        # Exact clearance by a separating plane (n, b) with |n| <= 1: the camera centre
        # lies at least the clearance in front of it and every box vertex behind it.
        def plane(q, k=k, V=V):
            nrm, b = S[:3, k], S[3, k]
            return ca.vertcat(ca.dot(nrm, t) - b - q, (b - ca.mtimes(nrm.T, V)).T,
                              1 - ca.dot(nrm, nrm))
        add(Row("collision", f"collision camera/obstacle box[{k}]", "length"), dist(t),
            plane if S is not None else None, k)
    if st.visibility:
        # Obstacles must not meet a viewing cone (hull of the camera centre and the entity's
        # ball; a segment for a point). NLP: a separating plane per pair, camera centre and
        # ball at least `sight` in front, the obstacle behind (exact: convex sets are disjoint
        # iff a plane separates them). Report: the exact distance by sight_clearance.
        # The report's clearance is one SX function per obstacle kind, inlined per pair (the
        # golden-section graph took ~20 ms of Python per pair to build).
        # Each clearance function is built only if the scene has that obstacle kind.
        obstacles = [(f"obstacle box[{k}]", _as_function(box_sight_clearance, (3, 3, 1, 15)),
                      frame, V, 0.0) for k, (frame, V, _) in enumerate(boxes)]
        for k in range(st.balls):
            obstacles.append((f"obstacle ball[{k}]",
                              _as_function(ball_sight_clearance, (3, 3, 1, 4)),
                              P["balls"][:, k], P["balls"][:3, k], P["balls"][3, k]))
        col = st.boxes
        for i, lab in enumerate(labels):
            ci = P["centers"][:, i]
            for name, sight, ob, V, rb in obstacles:
                def plane(q, col=col, ci=ci, V=V, rb=rb, ri=r[i]):
                    nrm, b = S[:3, col], S[3, col]
                    return ca.vertcat(ca.dot(nrm, t) - b - q, ca.dot(nrm, ci) - b - ri - q,
                                      (b - ca.mtimes(nrm.T, V) - rb).T, 1 - ca.dot(nrm, nrm))
                args = (t, ci, r[i], ob)
                if sights is not None:
                    sights.append((len(rows), sight, args))
                add(Row("visibility", f"visibility {lab}/{name}", "length"),
                    0 if sights is not None else sight(*args), plane if S is not None else None, col)
                col += 1
    for row, report, nlp in extra:
        add(row, report, nlp)
    assert len(rows) == st.n_rows
    return ca.vertcat(*g), ca.vertcat(*rep), rows


@lru_cache(maxsize=None)
def _as_function(formula, sizes: tuple) -> ca.Function:
    """formula (of column vectors of these sizes) as one SX function: a call inlines the same
    expression, built once (the occlusion pairs, n(n-1)/2 of them, cost 0.47 s of Python graph
    building on 24 spheres when each pair ran the formula)."""
    args = [ca.SX.sym(f"a{k}", n) for k, n in enumerate(sizes)]
    return ca.Function(formula.__name__, args, [formula(*args)])


@lru_cache(maxsize=64)
def _report_rows(st: Structure) -> tuple:
    """The report rows of a structure (names, kinds, units), without building a solver."""
    return margin_model(st).rows


def _box(P: dict, k: int):
    """(frame, vertices (3, 8), signed distance function) of box k from the parameters."""
    frame = P["box_frames"][:, k]
    return frame, P["box_vertices"][:, 8 * k:8 * (k + 1)], _frame_distance(frame)


def _frame_parts(frame) -> tuple:
    """(centre (3,), half sizes (3,), axes R (3, 3) by column) of a box frame (15,)."""
    return frame[:3], frame[3:6], ca.reshape(frame[6:], 3, 3)


def _frame_distance(frame):
    """Signed distance function of the box with frame (centre, half sizes, axes by column)."""
    centre, half, R = _frame_parts(frame)
    return lambda x: cons.box_distance(x, centre, half, R)


def box_sight_clearance(apex, center, radius, frame):
    """cons.box_sight_clearance of a viewing cone to the box of this frame (length)."""
    return cons.box_sight_clearance(apex, center, radius, *_frame_parts(frame))


def ball_sight_clearance(apex, center, radius, ball):
    """cons.sight_clearance of a viewing cone to the ball (centre, radius) (length)."""
    return cons.sight_clearance(apex, center, radius,
                                lambda x: cons.ball_distance(x, ball[:3], ball[3]))


def ramped_requirement(full, start, end, w, width: float = END_RAMP):
    """Requirement of each row at path parameters w: `full` inside, ramping linearly from
    `start` at w = 0 and from `end` at w = 1 over `width` of w; (n_rows, len(w)).

    CasADi (symbolic scalar w) or numbers (w an array); one formula for the NLP and the
    dense check."""
    if isinstance(w, (ca.SX, ca.MX)):
        fmax, times = ca.fmax, ca.mtimes
    else:  # numbers: numpy broadcasting, (n_rows, 1) times (1, n_w)
        w = np.asarray(w, float).reshape(1, -1)
        full, start, end = (np.asarray(v, float).reshape(-1, 1) for v in (full, start, end))
        fmax, times = np.maximum, np.multiply
    h0 = fmax(0, 1 - w / width)
    h1 = fmax(0, 1 - (1 - w) / width)
    return full + times(start - full, h0) + times(end - full, h1)


def required_margins(rows, margins) -> np.ndarray:
    """Required value of each report row, from the scenario's Margins."""
    by_kind = {"depth": margins.depth, "fov": margins.image_px, "occlusion": margins.occlusion_deg,
               "collision": margins.clearance, "occlusion_eq19": 0.0,
               "visibility": margins.visibility,
               # joint rows: their limits, less joint_margin, and floor are in the margin
               "joint": 0.0, "joint_speed": 0.0, "manipulability": 0.0}
    return np.array([by_kind[row.kind] for row in rows], float)


# --- building the NLP ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Built:
    structure: Structure
    params: _Params
    plugin: str  # CasADi nlpsol plugin
    nlp: dict
    options: dict
    margins_fn: ca.Function  # (w, x, p) -> report margins
    nlp_fn: ca.Function  # (w, x, s, p) -> nlp margins
    n_x: int
    n_g: int
    grid: np.ndarray
    build_time_s: float
    rows: tuple
    selection: Selection | None = None  # adaptive: the (w, row) pairs held
    fixed: np.ndarray | None = None  # variables fixed at their start value (unused separators)
    rows_index: np.ndarray | None = None  # adaptive: NLP rows held, into the point-major vec(G)
    # The lifted NLP (IPOPT, ``build``): its x and g end with n_lift pose numbers and as many
    # equality rows; lift_fn (x path, p) -> those pose numbers, eq_duals_fn (x, p, lam_g of
    # the margin rows) -> the equality rows' multipliers that make the Lagrangian stationary.
    n_lift: int = 0
    lift_fn: ca.Function | None = None
    eq_duals_fn: ca.Function | None = None

    def solver(self, warm: bool = False, wall_s: float | None = None,
               push: float | None = None, max_iter: int | None = None) -> ca.Function:
        """A fresh solver instance (~2 ms over the cached derivative functions); `warm`: IPOPT
        starts from the given primal-dual point instead of pushing it into the interior (by
        `push`, default 1e-9, of its bounds and multipliers); wall_s: IPOPT stops after this
        many seconds of wall time (the plan's time left); max_iter: at most this many
        iterations (the plan's iteration budget left), besides the structure's own cap.

        Fresh for every solve because solvers keep state between calls (qpOASES hot-starts
        each QP from the previous call's active set), which made results depend on what was
        solved before; the same problem must give the same numbers."""
        if self.plugin == "sqpmethod":
            opts = self.options if max_iter is None else \
                {**self.options, "max_iter": min(int(self.options["max_iter"]), max_iter)}
            with _c_stdout_silenced():  # qpOASES prints its licence banner from C
                return ca.nlpsol("planner", self.plugin, self.nlp, opts)
        ipopt = {**self.options["ipopt"], **(_IPOPT_WARM if warm else {})}
        if warm:  # a warm start that needs more than a cold solve would is abandoned early
            ipopt["max_iter"] = min(int(ipopt["max_iter"]), WARM_MAX_ITER)
            if push is not None:
                ipopt.update(warm_start_bound_push=push, warm_start_mult_bound_push=push)
        if max_iter is not None:
            ipopt["max_iter"] = min(int(ipopt["max_iter"]), max_iter)
        if wall_s is not None:
            ipopt["max_wall_time"] = max(float(wall_s), 0.01)
        return ca.nlpsol("planner", self.plugin, self.nlp, {**self.options, "ipopt": ipopt})


# The KKT systems are small (§4.2's rounds: 200-330 rows), so MUMPS's per-call work, not the
# factorization itself, dominates: its automatic row/column scaling and permutation and IPOPT's
# compulsory iterative-refinement step cost more than they buy. Without them §4.2's solves take
# 28 % fewer instructions (~13 % less CPU), with the same iterations, statuses and objectives
# (to 1e-6) on the scenes of docs/performance.md, session 8 (exch).
_IPOPT_LINEAR = {"mumps_permuting_scaling": 0, "mumps_scaling": 0, "min_refinement_steps": 0}

# The exchange's round 0 from the path guess: the barrier parameter from the quality-function
# oracle alone, with its affine predictor as a corrector. §4.2's round 0 from the straight line
# took 17 iterations, the first five wandering to objective 2.85 and back (the globalisation's
# monotone phase at mu 0.06); with these 11 (docs/performance.md, session 9: the same statuses
# and objectives on the wide set). Not in warm rounds or the screening (more iterations on
# §4.1), nor in a failed round's cold re-solve (on a 134 deg scene it then ended elsewhere).
_IPOPT_COLD_ROUND = {"adaptive_mu_globalization": "never-monotone-mode", "corrector_type": "affine"}

# Re-solving from a previous primal-dual solution (scripts/bench.py, §4.2 with the goal moved
# by 1 %: 37 iterations / 307 ms cold, 8 / 59 ms with these).
_IPOPT_WARM = {"warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
               "warm_start_mult_bound_push": 1e-9, "mu_init": 1e-6}
# An exchange round starts from the previous round's solution with new rows that it violates
# (their multipliers 0): pushed only 1e-9 into the interior, the slacks and multipliers of the
# old active rows pin IPOPT to the old boundary and such rounds ran into WARM_MAX_ITER and a
# cold re-solve (§4.1 + Panda joint plan: rounds 1-3, 40 + 45-50 iterations each). Pushed 1e-6
# (docs/performance.md, session 6): 11-16 iterations, 9 -> 6 rounds, 3.4 -> 0.8 s; §4.1 free plan
# 10 -> 8 rounds; §4.2 the same 39 iterations; 1e-5 and 1e-4 measured alike.
EXCHANGE_PUSH = 1e-6
# Iteration cap of a warm-started solve, after which the callers fall back (the exchange
# re-solves cold from the same point, a warm-started plan runs the route search). Warm exchange
# rounds that converged took 5-32 iterations on §4.2, §4.1, the fly-around and
# obstacle_course; on a 143 deg generated scene (tests/transcription_cases.py scene 14) they
# ran 65-100 where the cold re-solve needed 24-39 (1053 -> 822 iterations for the plan, same
# objective). Same statuses and objectives on all 30 scenes of scripts/adaptive_vs_uniform.py.
WARM_MAX_ITER = 40
# A warm exchange round moves the optimum a little (§4.2's last: the objective by 1.6e-4), and
# IPOPT needs 5-13 iterations for it: its multipliers of rows that leave the active set decay
# only geometrically from a warm start. SQP (CasADi's sqpmethod, qpOASES; the unlifted NLP,
# exact Hessian) from the same primal-dual point converges in 1-5 iterations on the wide set
# (docs/performance.md, session 9: §4.2's rounds 5 + 11 -> 4 + 3 iterations, the same statuses
# and objectives to 1e-7), and round 0 from the guess on the coarse cover in 6 where IPOPT
# took 11. Without separating planes only (its QPs over them fail, see plan_path) and not for
# joint paths; a round SQP does not converge within its cap is solved by IPOPT as before. Its
# tolerances are tighter than IPOPT's tol: the same optimum. Opt-in (planner.sqp_rounds): the
# design solves the NLP with IPOPT, and by default every solve is IPOPT's.
SQP_ROUND = {"max_iter": 10, "tol_pr": 1e-9, "tol_du": 1e-9}
SQP_ROUND_ZERO_MAX_ITER = 15

# The solver returns x, f, g and the multipliers itself; CasADi's post-processing (lam_p, a
# recomputed lam_x, f, g) needs the Lagrangian's gradient, which every nlpsol derived anew by
# reverse mode over the mapped per-point functions: 0.18-0.27 s per solver on 24 spheres
# (perf: Nlpsol::init -> Map::get_reverse), 2 ms without; same x, f, g, lam_g, lam_x.
_NO_NLP_GRAD = {"no_nlp_grad": True, "calc_lam_p": False, "calc_lam_x": False,
                "calc_f": False, "calc_g": False}

# nWSR bounds each QP's active-set work (qpOASES QPs are dense).
_QPOASES_OPTIONS = {"printLevel": "none", "error_on_fail": False, "nWSR": 2000}


def _point_derivatives(mm: "MarginModel", n_path: int, full: bool, rows: tuple[int, int],
                       lifted: bool = False) -> tuple[ca.Function, ca.Function]:
    """Per-collocation-point Jacobian and Lagrangian-Hessian blocks of the NLP margins rows
    first .. stop - 1 = ``rows`` of a point (a ``MarginModel.groups`` entry, or one row).

    The margins depend on the path coefficients x only through the point's pose numbers y
    (Cayley vector and camera centre, ``MarginModel.pose_fn``), which are affine in x, so they
    are differentiated in y. `lifted` (``build``'s lifted NLP holds y as variables of its own):
    the blocks are in z = (y, separators s). Otherwise in z = (x, s), chained exactly:
    dg/dx = dg/dy A, H_xx = A^T H_yy A with A = dy/dx (an MX composition; substituting y(x)
    symbolically cost 0.29 of 0.52 s on 24 spheres for the same numbers). Either way
    jac(w, z, s, p) -> (g, dg/dz, dg/ds) and hess(w, z, s, p, lam) -> (H_zz, H_zs, H_ss) of
    lam^T g, the diagonal blocks upper-triangular unless `full` (sqpmethod's QPs take the
    whole Hessian). Derived on the small per-point SX graph, so building costs do not grow
    with N (docs/design.md §7)."""
    # Upper triangles for every solver (one SX derivation; sqpmethod's whole blocks follow)
    jac_y, hess_y, _ = _y_derivatives(mm.structure, rows, False)
    if lifted:  # IPOPT only: its Hessian is the upper triangle
        return jac_y, hess_y
    n_sep = n_separators(mm.structure)
    W, X, S = ca.MX.sym("w"), ca.MX.sym("x", n_path), ca.MX.sym("s", 4, n_sep)
    Pm, Lam = ca.MX.sym("p", mm.params.size), ca.MX.sym("lam", jac_y.size1_out(0))
    Y, Am = mm.pose_fn(W, X, Pm), mm.pose_jac_fn(W, Pm)
    G, Jy, Js = jac_y(W, Y, S, Pm)
    Hyy, Hys, Hss = hess_y(W, Y, S, Pm, Lam)
    Hyy = Hyy + ca.tril(Hyy.T, False)  # hess_y holds H_yy's upper triangle: the whole, exactly
    if full:
        Hss = Hss + ca.tril(Hss.T, False)
    tri = (lambda M: M) if full else ca.triu
    jac = ca.Function("point_jac", [W, X, S, Pm], [G, ca.mtimes(Jy, Am), Js])
    hess = ca.Function("point_hess", [W, X, S, Pm, Lam],
                       [tri(ca.mtimes([Am.T, Hyy, Am])), ca.mtimes(Am.T, Hys), Hss])
    return jac, hess


@lru_cache(maxsize=256)
def _y_derivatives(st: Structure, rows: tuple[int, int], full: bool
                   ) -> tuple[ca.Function, ca.Function, ca.Function]:
    """SX blocks of ``_point_derivatives`` in the pose numbers y (a margin model's structure):
    jac(w, y, s, p) -> (g, dg/dy, dg/ds), hess(w, y, s, p, lam) -> (H_yy, H_ys, H_ss) of
    lam^T g, the diagonal blocks upper-triangular unless `full`, and value(w, y, s, p) -> g
    (the lifted NLP's g at IPOPT's trial points: these rows only, not the point's all).
    Derived once for both the lifted NLP and the chained blocks."""
    mm = margin_model(st)
    n_sep = n_separators(st)
    w, s, p = ca.SX.sym("w"), ca.SX.sym("s", 4, n_sep), ca.SX.sym("p", mm.params.size)
    ny = mm.pose_fn.size1_out(0)
    ys, sv = ca.SX.sym("y", ny), ca.vec(s)
    g = mm.inner_fn(ys, s, w, p)[rows[0]:rows[1]]
    lam = ca.SX.sym("lam", g.numel())
    H = ca.hessian(ca.dot(lam, g), ca.vertcat(ys, sv))[0]
    tri = (lambda M: M) if full else ca.triu
    return (ca.Function("point_jac_y", [w, ys, s, p], [g, ca.jacobian(g, ys), ca.jacobian(g, sv)]),
            ca.Function("point_hess_y", [w, ys, s, p, lam],
                        [tri(H[:ny, :ny]), H[:ny, ny:], tri(H[ny:, ny:])]),
            ca.Function("point_g_y", [w, ys, s, p], [g]))


@dataclass(frozen=True)
class MarginModel:
    """The margins of a structure along a path, without derivatives or a solver: enough for
    the end poses, the straight line and dense checks (``evaluate_margins``)."""

    structure: Structure
    params: _Params
    margins_fn: ca.Function  # (w, x, p) -> report margins
    nlp_fn: ca.Function  # (w, x, s, p) -> nlp margins
    pose_fn: ca.Function  # (w, x, p) -> y: Cayley vector, camera centre (and e), affine in x
    inner_fn: ca.Function  # (y, s, w, p) -> nlp margins
    rows: tuple
    layout: tuple  # (first, stop, separator column or -1) of each report row's NLP rows
    m: int  # NLP rows per point
    # margins_fn evaluated by numpy (``evaluate_margins``): a joint path's, whose joint rows
    # are not margins of the pose alone (a camera path's margins are those of its poses)
    margins_vec: Vectorized | None = None
    # (first, stop) NLP rows of each row group: each group's derivatives are a per-point
    # function of their own, evaluated only at the points that hold one of its rows (a joint
    # path's joint rows apart from the camera's: docs/design.md §17)
    groups: tuple = ()
    centre_fn: ca.Function | None = None  # (w, x, p) -> camera centre t(w) in F° (3,)
    frame_fn: ca.Function | None = None  # camera path: (w, x, p) -> (vec R(w), t(w)) (12,)
    frame_vec: Vectorized | None = None  # frame_fn by numpy (faster than CasADi's map)
    pose_jac_fn: ca.Function | None = None  # (w, p) -> d pose_fn / dx (constant in x)


def margin_model(st: Structure) -> MarginModel:
    """Per-point margin functions of a structure (any collocation, solver or objective; cheap:
    no derivatives, which for 24 spheres cost seconds and are needed only to solve)."""
    return _margin_model(replace(st, collocation=1, objective="none", solver="ipopt",
                                 max_iter=0, max_cpu_time=0.0))


@lru_cache(maxsize=16)
def _margin_model(st: Structure) -> MarginModel:
    params = _Params(st)
    shape = st.shape
    n_sep = n_separators(st)
    w, x = ca.SX.sym("w"), ca.SX.sym("x", st.n_path)
    s = ca.SX.sym("s", 4, n_sep)
    p = ca.SX.sym("p", params.size)
    P = params.unpack(p)
    if isinstance(shape, JointShape):  # the pose numbers are q(w), dq/dw: the camera by FK
        q_x, dq_x = joint_path.joints_and_rates(shape, w, x[:shape.size], P["q_start"],
                                                P["q_end"])
        y_of_x = ca.vertcat(q_x, dq_x, x[shape.size:])
        y = ca.SX.sym("y", y_of_x.numel())
        q, dq = y[:shape.n], y[shape.n:2 * shape.n]
        R, t = joint_path.camera_pose(joint_path.robot_of(shape), q, P["arm_frame"],
                                      P["hand_eye"], P["arm_scale"])
        extra = [(Row(*name), *row) for name, row in
                 zip(joint_path.row_names(shape), joint_path.rows(shape, w, q, dq, P))]
    else:
        a, b = shape.split(x[:shape.size])
        # The pose numbers of the point (R = R_p Cay(q), as vsplan.path.pose_at), affine in x.
        y_of_x = ca.vertcat(cayley_at(w, P["q_f"], a, P["q_0"]),
                            translation_at(w, P["t_f"], b, P["length"]), x[shape.size:])
        y = ca.SX.sym("y", y_of_x.numel())
        R, t = ca.mtimes(P["pivot"], matrix_from_cayley(y[:3])), y[3:6]
        extra = ()
        frame_y = ca.Function("frame_y", [y, w, p], [ca.vertcat(ca.vec(R), t)])
    low = y[-1] * P["relax"] if st.elastic else 0  # e, the last pose number
    req = ramped_requirement(P["req"] - low, P["req_start"] - low, P["req_end"] - low, w)
    layout: list = []
    g_nlp, g_rep, rows = _margins(st, R, t, P, S=s, req=req, layout=layout, extra=extra)
    inner = ca.Function("nlp_margins_y", [y, s, w, p], [g_nlp])
    report = ca.Function("margins_y", [y, w, p], [g_rep])
    margins = ca.Function("margins", [w, x, p], [report(y_of_x, w, p)])
    m = int(g_nlp.numel())
    cut = layout[len(rows) - len(extra)][0] if extra else m  # the added rows' NLP rows come last
    centre_y = ca.Function("centre_y", [y, w, p], [t])
    centre = ca.Function("centre", [w, x, p], [centre_y(y_of_x, w, p)])
    joint = isinstance(shape, JointShape)
    frame = None if joint else ca.Function("frame", [w, x, p], [frame_y(y_of_x, w, p)])
    return MarginModel(st, params, margins,
                       ca.Function("nlp_margins", [w, x, s, p], [inner(y_of_x, s, w, p)]),
                       ca.Function("pose_y", [w, x, p], [y_of_x]), inner,
                       tuple(rows), tuple(layout), m, vectorize(margins) if joint else None,
                       ((0, cut), (cut, m)) if 0 < cut < m else ((0, m),), centre,
                       frame, None if joint else vectorize(frame),
                       ca.Function("pose_jac", [w, p], [ca.jacobian(y_of_x, x)]))  # y affine in x


def _derivation_structure(st: Structure) -> Structure:
    """What the per-point functions depend on: not the collocation nor the solver's limits
    (otherwise the screening's iteration cap makes its coarse build derive them again)."""
    return replace(st, collocation=1, max_iter=0, max_cpu_time=0.0)


def _point_functions(st: Structure, lifted: bool = False) -> tuple:
    """Per-point functions of a structure (any collocation, iteration or time limit): params,
    NLP margins, report margins, the objective, rows, the NLP-row layout, the row groups with
    their derivative blocks ((first, stop, jac, hess) each; in the pose numbers if `lifted`,
    see ``_point_derivatives``) and the NLP rows per point."""
    return _derived(_derivation_structure(st), lifted)


@lru_cache(maxsize=16)
def _derived(st: Structure, lifted: bool = False) -> tuple:
    """``_point_functions`` of a derivation structure."""
    mm = margin_model(st)
    full = st.solver == "sqpmethod"  # its QPs take the whole Hessian; IPOPT the upper triangle
    groups = tuple((a, b, *_point_derivatives(mm, st.n_path, full, (a, b), lifted))
                   for a, b in mm.groups)
    return mm.params, mm.nlp_fn, mm.margins_fn, _objective(st), mm.rows, mm.layout, groups, mm.m


@lru_cache(maxsize=16)
def _objective(st: Structure) -> ca.Function:
    """(x, p) -> (objective, gradient, Hessian) of a derivation structure, the Hessian's upper
    triangle unless sqpmethod; one for the lifted and the unlifted NLP (derived once, 5-10 ms
    on §4.1)."""
    shape, n_path = st.shape, st.n_path
    full = st.solver == "sqpmethod"
    params = _Params(st)
    x, p = ca.SX.sym("x", n_path), ca.SX.sym("p", params.size)
    P = params.unpack(p)
    if st.objective == "length" and isinstance(shape, JointShape):
        obj = joint_path.length_objective(shape, x[:shape.size], P["q_start"], P["q_end"])
    elif st.objective == "length":
        obj = length_objective(shape, x[:shape.size], P["q_f"], P["t_f"], P["length"], P["q_0"])
    elif st.objective == "none":
        obj = ca.SX(0)
    else:
        raise ValueError(f"planner.objective: unknown objective {st.objective!r} (length | none)")
    if st.elastic:  # the worst scaled violation, and a little length to keep the path tame
        obj = x[shape.size] + ELASTIC_LENGTH_WEIGHT * obj
    H_obj, grad = ca.hessian(obj, x)  # the gradient comes with it (derived once)
    return ca.Function("objective", [x, p], [obj, grad, H_obj if full else ca.triu(H_obj)])


@lru_cache(maxsize=32)
def build(st: Structure, sel: Selection | None = None) -> Built:
    """Build the NLP solver and the margin functions: every row at st.collocation evenly
    spaced interior points, or (sel) the (w, row) pairs of a transcription.Selection.

    The constraint Jacobian and the Lagrangian Hessian are assembled from per-point blocks
    instead of letting CasADi expand and differentiate the whole N-point graph: same values, a
    fraction of the build time and memory. The per-point functions are shared by every N and
    selection. IPOPT's NLP of a selection (the exchange's rounds) is lifted: its variables are
    (path x, separators, the pose numbers y_j of every point), with the linear equality rows
    y_j = y(w_j, x) after the margin rows, so a margin row's Jacobian is dense in its point's
    y_j only, not in all of x. The same problem; the KKT system that MUMPS factors then has
    small per-point fronts instead of one dense front over every row (docs/performance.md,
    session 7). Uniform grids (the route screening, the uniform transcription) stay in x: the
    screening's cold solves, lifted, ended at other local optima from the same guesses
    (docs/performance.md, session 7). The lifting is hidden in ``_solve_once``: attempts hold x and multipliers of the unlifted NLP."""
    t0 = time.perf_counter()
    full = st.solver == "sqpmethod"
    lifted = not full and sel is not None
    params, nlp_fn, margins_fn, objective, rows, layout, groups, m = \
        _point_functions(st, lifted)
    mm = margin_model(st)
    n_path, n_sep = st.n_path, n_separators(st)
    if sel is None:
        grid = np.arange(1, st.collocation + 1) / (st.collocation + 1)  # ends checked apart
        idx, fixed = None, None
    else:
        grid = np.asarray(sel.w, float)
        idx, fixed = _selected(sel, layout, m, n_path, n_sep)
    N = len(grid)
    ny = mm.pose_fn.size1_out(0) if lifted else 0  # pose numbers per point held as variables
    n_pub = n_path + 4 * n_sep * N
    W = ca.DM(grid).T
    X = ca.MX.sym("x", n_pub + ny * N)
    Pm = ca.MX.sym("p", params.size)
    n_g = m * N if idx is None else len(idx)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", n_g + ny * N)
    Xpath = X[:n_path]
    Svars = ca.reshape(X[n_path:n_pub], 4, n_sep * N)  # point j: columns j n_sep .. (j+1) n_sep
    Yvars = ca.reshape(X[n_pub:], ny, N)
    f, grad_f, hess_f = objective(Xpath, Pm)
    # Per unit (a row group, or one row held alone: ``_row_units``) its per-point blocks at its
    # points, stacked unit by unit (v); `where` maps the NLP's rows (point-major, as in
    # vec(G)) into v.
    flat = np.arange(m * N) if idx is None else idx
    point, row = flat // m, flat % m
    where, parts, n_v = np.empty(len(flat), int), [], 0
    for a, b, jac, hess, pts in _row_units(st, sel, layout, groups, N, lifted):
        inside = (row >= a) & (row < b) & np.isin(point, pts)
        where[inside] = n_v + np.searchsorted(pts, point[inside]) * (b - a) + row[inside] - a
        value = _y_derivatives(mm.structure, (a, b), full)[2] if lifted else None
        parts.append((b - a, jac, hess, value, pts, n_v))
        n_v += (b - a) * len(pts)
    stacked = n_v == n_g and np.array_equal(where, np.arange(n_g))  # v is the NLP's g
    pick = None if stacked else ca.DM(ca.Sparsity.triplet(n_g, n_v, list(range(n_g)),
                                                          where.tolist()), 1.0)
    lam_m = lam_g[:n_g]  # the margin rows' (the equality rows are linear)
    lam_v = lam_m if stacked else ca.mtimes(pick.T, lam_m)  # unselected rows: multiplier 0

    def spread(n: int, pts: np.ndarray, every: bool):
        """M (rows, n per point of pts) -> M placed among all N points' columns."""
        if every:
            return lambda M: M
        cols = (n * pts[:, None] + np.arange(n)).ravel()
        E = ca.DM(ca.Sparsity.triplet(len(cols), n * N, list(range(len(cols))), cols.tolist()), 1.0)
        return lambda M: ca.mtimes(M, E)

    g_v, g_val, jac_v, Hxx, Hxs, Hss_diag, Hyy, Hsy = [], [], [], 0, 0, 0, 0, 0
    for nk, jac, hess, value, pts, offset in parts:
        Nk, every = len(pts), len(pts) == N
        Wk = W if every else ca.DM(grid[pts]).T
        # one indexing node each, not one per point (a round's build: ~40 points)
        Sk = Svars if every or not n_sep else Svars[:, (n_sep * pts[:, None]
                                                        + np.arange(n_sep)).ravel().tolist()]
        lam_k = ca.reshape(lam_v[offset:offset + nk * Nk], nk, Nk)
        if ny:  # lifted: the blocks are per point in its own y_j
            Yk = Yvars if every else Yvars[:, pts.tolist()]
            G, Jz, Js = jac.map(Nk, "serial")(Wk, Yk, Sk, Pm)
            g_val.append(ca.vec(value.map(Nk, "serial")(Wk, Yk, Sk, Pm)))
            Hyy_k, Hys_k, Hss_k = hess.map("point_hess_map", "serial", Nk, [3], [])(
                Wk, Yk, Sk, Pm, lam_k)
            on_y = spread(ny, pts, every)
            Hyy = Hyy + on_y(on_y(ca.diagcat(*ca.horzsplit(Hyy_k, ny))).T).T
            J_x, J_y = ca.MX(nk * Nk, n_path), on_y(ca.diagcat(*ca.horzsplit(Jz, ny)))
        else:
            G, Jz, Js = jac.map(Nk, "serial")(Wk, Xpath, Sk, Pm)
            Hxx_k, Hys_k, Hss_k = hess.map("point_hess_map", "serial", Nk, [1, 3], [0])(
                Wk, Xpath, Sk, Pm, lam_k)
            Hxx = Hxx + Hxx_k
            J_y = None
            J_x = ca.vertcat(*ca.horzsplit(Jz, n_path)) if n_path else ca.MX(nk * Nk, 0)  # degree 1/1
        g_v.append(ca.vec(G))
        J_s = None
        if n_sep:
            # the unit's separator columns among all points' (identity when it has them all)
            on_s = spread(4 * n_sep, pts, every)
            D = ca.diagcat(*ca.horzsplit(Hss_k, 4 * n_sep))
            Hss_diag = Hss_diag + on_s(on_s(D).T).T
            if ny:  # (separator, y) block of the upper triangle
                Hsy = Hsy + on_y(on_s(ca.diagcat(*ca.horzsplit(Hys_k, 4 * n_sep))).T)
            else:
                Hxs = Hxs + on_s(Hys_k)
            J_s = on_s(ca.diagcat(*ca.horzsplit(Js, 4 * n_sep)))
        jac_v.append(ca.horzcat(*(M for M in (J_x, J_s, J_y) if M is not None)))
    H_top = lam_f * hess_f + Hxx
    jac_g = ca.vertcat(*jac_v)
    # Blocks of (x, separators, y); IPOPT reads the upper triangle, sqpmethod the whole.
    sizes = (n_path, 4 * n_sep * N, ny * N)
    given = {(0, 0): H_top, (0, 1): Hxs, (1, 1): Hss_diag, (1, 2): Hsy, (2, 2): Hyy,
             (1, 0): Hxs.T if full and n_sep else 0}
    on = [k for k in range(3) if sizes[k]]
    H = ca.blockcat([[given.get((i, j)) if isinstance(given.get((i, j)), ca.MX)
                      else ca.MX(sizes[i], sizes[j]) for j in on] for i in on])
    grad_f = ca.vertcat(grad_f, ca.MX(4 * n_sep * N + ny * N, 1))
    g_all = ca.vertcat(*g_v)
    # IPOPT evaluates g alone at every trial point: from the margins, not from the Jacobian
    # function, whose SX evaluation computes the derivatives too (§4.2 + Panda: 4x the work);
    # lifted, from each unit's own rows (a point holding one row evaluates that row only).
    if ny:
        g_nlp = ca.vertcat(*g_val)
        g_nlp = g_nlp if stacked else g_nlp[where.tolist()]
    else:
        g_nlp = ca.vec(nlp_fn.map(N, "serial")(W, Xpath, Svars, Pm))
        g_nlp = g_nlp if idx is None else g_nlp[idx.tolist()]
    if not stacked:
        g_all, jac_g = ca.mtimes(pick, g_all), ca.mtimes(pick, jac_g)
    lift = eq_duals = None
    if ny:
        # y_j - y(w_j, x) = 0, y affine in x: the Jacobian is (-dy/dx, 0, I), constant.
        xs = ca.MX.sym("x", n_path)
        lift = ca.Function("lift", [xs, Pm], [ca.vec(mm.pose_fn.map(N, "serial")(W, xs, Pm))])
        A = (ca.vertcat(*ca.horzsplit(mm.pose_jac_fn.map(N, "serial")(W, Pm), n_path)) if n_path
             else ca.MX(ny * N, 0))  # degree 1/1: no free coefficient
        eq = ca.vec(Yvars) - lift(Xpath, Pm)
        J_eq = ca.horzcat(-A, ca.MX(ny * N, 4 * n_sep * N), ca.MX.eye(ny * N))
        # At a point where the margin rows have multipliers lam (lam_g's first n_g), the
        # equality rows' that make the Lagrangian stationary in y: -(dg/dy)^T lam (a warm start's).
        eq_duals = ca.Function("eq_duals", [X, Pm, lam_g], [-ca.mtimes(jac_g[:, n_pub:].T, lam_m)])
        g_nlp, g_all, jac_g = ca.vertcat(g_nlp, eq), ca.vertcat(g_all, eq), ca.vertcat(jac_g, J_eq)
    # Dense, for any structure: IPOPT's interface reads the gradient as a dense vector
    # (structural zeros for the separators made it diverge on §4.1: 374 iterations, infeasible).
    grad_f = ca.densify(grad_f)
    derivatives = {
        "jac_g": ca.Function("nlp_jac_g", [X, Pm], [g_all, jac_g], ["x", "p"], ["g", "jac_g_x"]),
        "grad_f": ca.Function("nlp_grad_f", [X, Pm], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
        "hess_lag": ca.Function("nlp_hess_l", [X, Pm, lam_f, lam_g], [H],
                                ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]),
    }
    nlp = {"x": X, "p": Pm, "f": f, "g": g_nlp}
    if st.solver == "ipopt":
        opts = {
            "expand": False, "print_time": False, **_NO_NLP_GRAD, **derivatives,
            "ipopt": {"print_level": 0, "sb": "yes", "max_iter": st.max_iter,
                      "max_cpu_time": st.max_cpu_time, "tol": 1e-8,
                      "mu_strategy": "adaptive",
                      # Measured by scripts/bench.py: 34 -> 20 iterations on §4.2, 40 -> 28
                      # on §4.1 (and a better local optimum there), same objective on §4.2.
                      "alpha_for_y": "safer-min-dual-infeas", **_IPOPT_LINEAR},
        }
    elif st.solver == "sqpmethod":
        jac_fg = ca.Function("nlp_jac_fg", [X, Pm], [f, grad_f, g_all, jac_g],
                             ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])
        opts = {
            "expand": False, "print_time": False, "print_header": False, **_NO_NLP_GRAD,
            "hess_lag": derivatives["hess_lag"], "jac_fg": jac_fg,
            "print_iteration": False, "print_status": False, "max_iter": min(st.max_iter, 50),
            "qpsol": "qpoases", "qpsol_options": _QPOASES_OPTIONS,
            "error_on_fail": False,
        }
    else:
        raise ValueError(f"planner.solver: unknown solver {st.solver!r} (ipopt | sqpmethod)")
    built = Built(st, params, st.solver, nlp, opts, margins_fn, nlp_fn, n_pub, n_g, grid,
                  0.0, rows, sel, fixed, idx, ny * N, lift, eq_duals)
    # Fail here, not in the first solve, if CasADi rejects the problem (an exchange round's
    # solve follows its build at once: ~1 ms saved a round).
    if sel is None:
        built.solver()
    return replace(built, build_time_s=time.perf_counter() - t0)


# A point that holds one row alone is evaluated by that row's own derivative functions when
# the row is held alone at ROW_FUNCTIONS_FROM points or more (each row's are derived once per
# structure), and the exchange adds mostly such points: a single row's Hessian and Jacobian
# cost a fraction of all the point's rows (measurements in docs/performance.md, session 7).
ROW_FUNCTIONS_FROM = 2


def _row_units(st: Structure, sel: Selection | None, layout, groups, N: int,
               lifted: bool = False) -> list:
    """(first, stop, jac, hess, points) of the per-point functions that evaluate a build's
    rows: each row held alone at enough points, then each row group at the points holding
    its other rows; points index the build's grid."""
    alone: dict = {}
    if sel is not None:
        for j, held in enumerate(sel.rows):
            if len(held) == 1:
                alone.setdefault(held[0], []).append(j)
    alone = {r: pts for r, pts in alone.items() if len(pts) >= ROW_FUNCTIONS_FROM}
    units, single = [], np.zeros(N, bool)
    for r, pts in sorted(alone.items()):
        a, b, _ = layout[r]
        units.append((a, b, *_row_derivatives(_derivation_structure(st), a, b, lifted),
                      np.array(pts)))
        single[pts] = True
    for a, b, jac, hess in groups:
        held = [j for j in range(N) if not single[j] and (
            sel is None or any(a <= layout[r][0] < b for r in sel.rows[j]))]
        if held:
            units.append((a, b, jac, hess, np.array(held)))
    return units


@lru_cache(maxsize=256)
def _row_derivatives(st: Structure, first: int, stop: int,
                     lifted: bool = False) -> tuple[ca.Function, ca.Function]:
    """_point_derivatives of NLP rows first .. stop - 1 of a structure (one report row)."""
    return _point_derivatives(margin_model(st), st.n_path, st.solver == "sqpmethod",
                              (first, stop), lifted)


def _selected(sel: Selection, layout, m: int, n_path: int, n_sep: int):
    """(NLP row indices into the point-major vec(G), mask of fixed variables) of a selection:
    a separator whose rows are not selected at its point is fixed at its initial value."""
    idx, fixed = [], np.zeros(n_path + 4 * n_sep * len(sel.w), bool)
    for j, held in enumerate(sel.rows):
        used = set()
        for r in held:
            a, b, sep = layout[r]
            idx.extend(range(j * m + a, j * m + b))
            used.add(sep)
        for c in range(n_sep):
            if c not in used:
                k = n_path + 4 * (j * n_sep + c)
                fixed[k:k + 4] = True
    return np.array(idx, int), fixed


# --- solving ------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)  # compared by identity (attempts.index): fields hold arrays
class Attempt:
    """One solver run from one initial guess."""

    x: np.ndarray
    objective: float
    solver_status: str
    solver_success: bool
    iterations: int
    solve_time_s: float
    min_slack: float  # min over the NLP rows at the collocation points (>= 0 feasible)
    duals: tuple = ()  # (lam_g, lam_x) at the solution, for warm starts
    route: int = 0  # index of the pivot (direction of the turn) it was solved with
    transcription: dict | None = None  # adaptive: rounds, pairs held, dense check
    selection: Selection | None = None  # adaptive: the (w, row) pairs x was solved with


def _initial_separators(built: Built, values: dict, xpath: np.ndarray) -> np.ndarray:
    """Separating planes for a path guess: normal from the obstacle towards what it must
    not touch (the camera centre, or the middle of a line of sight), offset at the obstacle."""
    st = built.structure
    n_sep = n_separators(st)
    if n_sep == 0:
        return np.zeros(0)
    obstacles = [values["box_vertices"][:, 8 * k:8 * (k + 1)] for k in range(st.boxes)]
    obstacles += [values["balls"][:, k] for k in range(st.balls)]

    def planes(toward, ob):
        """(4, n) planes at the n points toward (3, n)."""
        d = toward - (ob.mean(axis=1) if ob.shape == (3, 8) else ob[:3])[:, None]
        n = d / np.maximum(np.linalg.norm(d, axis=0), 1e-12)
        off = np.max(ob.T @ n, axis=0) if ob.shape == (3, 8) else ob[:3] @ n + ob[3]
        return np.vstack([n, off])

    grid = np.asarray(built.grid, float)
    mm, args = margin_model(st), (grid, xpath[:st.n_path], built.params.pack(values))
    T = (mm.frame_vec(*args)[0][9:] if mm.frame_vec is not None  # numpy: no map to create
         else np.array(mm.centre_fn.map(len(grid))(*args)).reshape(3, len(grid)))
    centers = np.asarray(values["centers"], float).reshape(3, -1)
    cols = [planes(T, obstacles[k]) for k in range(st.boxes)]
    if st.visibility:
        cols += [planes(0.5 * (T + centers[:, [i]]), ob) for i in range(centers.shape[1]) for ob in obstacles]
    S = np.stack(cols, axis=1)  # (4, n_sep, points)
    return S.ravel(order="F")


def orbit_guess(st: Structure, values: dict, samples: int = 41) -> np.ndarray:
    """Path coefficients of an orbit round the target: the rotation turns along the straight
    line of the pivot's chart, and the camera centre follows t(w) = c - R(w) d(w), where c is the
    target's mean centre and d(w) interpolates its camera-frame position between the ends, so
    the target stays in view; the translation polynomial is its least-squares fit."""
    shape = st.shape
    x = np.zeros(shape.size)
    if shape.n_trans == 0:
        return x
    c = np.asarray(values["centers"], float).reshape(3, -1).mean(axis=1)
    t_f, L = np.asarray(values["t_f"], float).reshape(3), float(values["length"])
    q_0, q_f, R_p = (ca.DM(np.asarray(values[k], float)) for k in ("q_0", "q_f", "pivot"))
    R_f = np.array(pose_at(shape, 1.0, ca.DM(x), q_f, ca.DM(t_f), L, q_0, R_p)[0])
    d0, d1 = c, R_f.T @ (c - t_f)
    w = np.linspace(0, 1, samples)[1:-1]
    rows, rhs = [], []
    for wk in w:
        R = np.array(pose_at(shape, wk, ca.DM(x), q_f, ca.DM(t_f), L, q_0, R_p)[0])
        t = c - R @ ((1 - wk) * d0 + wk * d1)
        # t(w) = w t_f + w (1 - w) L sum_k b_k w^k (vsplan.path): linear in b.
        rows.append([wk * (1 - wk) * L * wk**k for k in range(shape.n_trans)])
        rhs.append(t - wk * t_f)
    b = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]  # (n_trans, 3)
    x[3 * shape.n_rot:] = b.reshape(-1)  # column k = b_k, stacked as in PathShape.split
    return x


def initial_guesses(st: Structure, values: dict, n_starts: int, orbit: bool = False) -> list[np.ndarray]:
    """Path guesses: the straight line, with `orbit` an orbit round the target
    (``orbit_guess``), then detours around the straight line in evenly spread directions.

    A detour puts b_0 = alpha e with e perpendicular to t_f, so that the path bulges by
    alpha L / 4 at mid-path; distinct directions lead IPOPT to distinct local optima
    (over, under, beside an obstacle: docs/design.md §7).
    """
    shape = st.shape
    if isinstance(shape, JointShape):  # the free-camera plan followed, else the joint line
        return [np.asarray(g, float) for g in values.get("guesses", ())] or [np.zeros(shape.size)]
    guesses = [np.zeros(shape.size)] + ([orbit_guess(st, values)] if orbit else [])
    if n_starts <= 1 or shape.n_trans == 0:
        return guesses
    tf = np.asarray(values["t_f"], float).reshape(3)
    axis = tf / max(np.linalg.norm(tf), 1e-12)
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    for k in spread_order(n_starts - 1):
        phi = 2 * np.pi * k / (n_starts - 1)
        x = np.zeros(shape.size)
        x[3 * shape.n_rot:3 * shape.n_rot + 3] = 1.6 * (np.cos(phi) * e1 + np.sin(phi) * e2)
        guesses.append(x)
    return guesses


def _interleaved(guesses: list) -> list:
    """(route, guess) of each route's guesses (one list per route), the routes alternating."""
    return [(k, g[j]) for j in range(max(map(len, guesses), default=0))
            for k, g in enumerate(guesses) if j < len(g)]


def spread_order(n: int) -> list[int]:
    """0 .. n - 1 as directions 2 pi k / n round a circle, each next one farthest from those
    before it (ties: the smaller k): any first few spread round the circle, so a screening that
    stops early has looked to both sides (0, then the opposite side, then between)."""
    order = [0] if n else []
    while len(order) < n:
        gap = [min(min(abs(k - j), n - abs(k - j)) for j in order) if k not in order else -1
               for k in range(n)]
        order.append(int(np.argmax(gap)))
    return order


def _solve_once(built: Built, pvec: np.ndarray, values: dict, xpath0: np.ndarray,
                s0: np.ndarray | None = None, duals: tuple = (),
                deadline: float | None = None, push: float | None = None,
                lbx: np.ndarray | None = None, iterations: int | None = None) -> Attempt:
    """One solve from a path guess (separators s0 or their initial planes; duals
    (lam_g, lam_x) of a previous solution of this structure for a warm start, pushed `push`
    into the interior, see Built.solver); IPOPT stops at the deadline (time.perf_counter()
    value), if given, and after `iterations`, if given; lbx: lower bounds of the (unlifted)
    variables, if any."""
    st = built.structure
    x0 = np.concatenate([xpath0, _initial_separators(built, values, xpath0) if s0 is None else s0])
    solver = built.solver(warm=bool(duals), push=push, max_iter=iterations,
                          wall_s=None if deadline is None else deadline - time.perf_counter())
    n_x, n_g, n_lift = built.n_x, built.n_g, built.n_lift
    start = {"x0": x0, "p": pvec, "lbg": 0.0, "ubg": np.inf}
    if n_lift:  # the lifted NLP: its pose numbers start on the path, its equality rows hold
        x0 = np.concatenate([x0, np.asarray(built.lift_fn(xpath0[:st.n_path], pvec)).ravel()])
        start.update(x0=x0, ubg=np.concatenate([np.full(n_g, np.inf), np.zeros(n_lift)]))
    if built.fixed is not None and built.fixed.any() or lbx is not None:
        fixed = np.zeros(len(x0), bool) if built.fixed is None else \
            np.concatenate([built.fixed, np.zeros(n_lift, bool)])
        low = np.full(len(x0), -np.inf) if lbx is None else \
            np.concatenate([lbx, np.full(n_lift, -np.inf)])
        start.update(lbx=np.where(fixed, x0, low), ubx=np.where(fixed, x0, np.inf))
    if duals:
        lam_g0, lam_x0 = duals
        if n_lift:
            padded = np.concatenate([lam_g0, np.zeros(n_lift)])
            lam_g0 = np.concatenate([lam_g0, np.asarray(built.eq_duals_fn(x0, pvec, padded)).ravel()])
            lam_x0 = np.concatenate([lam_x0, np.zeros(n_lift)])
        start.update(lam_g0=lam_g0, lam_x0=lam_x0)
    # qpOASES prints its licence banner from C, ignoring printLevel.
    quiet = _c_stdout_silenced() if st.solver == "sqpmethod" else nullcontext()
    t0 = time.perf_counter()
    with quiet:
        sol = solver(**start)
    stopping.reraise()  # CasADi ends the solve at Ctrl-C / the time limit and drops the exception
    elapsed = time.perf_counter() - t0
    stats = solver.stats()
    g = np.array(sol["g"]).reshape(-1)[:n_g]
    status = str(stats.get("return_status", "unknown"))
    return Attempt(
        x=np.array(sol["x"]).reshape(-1)[:n_x],
        objective=float(sol["f"]),
        solver_status=status,
        solver_success=bool(stats.get("success", False)),
        iterations=int(stats.get("iter_count", -1)),
        solve_time_s=elapsed,
        min_slack=float(g.min()) if g.size else 0.0,
        duals=(np.array(sol["lam_g"]).reshape(-1)[:n_g], np.array(sol["lam_x"]).reshape(-1)[:n_x]),
    )


SQP_COARSE_COLLOCATION = 10
SCREEN_COLLOCATION = 12  # grid of the multi-start screening that only ranks the routes
# Grid of the screening whose solves are the exchange's round 0 (adaptive, with obstacles):
# every row at these points stays in every later round's NLP, so it is a coarse cover like
# the exchange's own. Measured on §4.1 and 15 generated obstacle scenes (docs/performance.md,
# session 6): plan stage 1.5-2.5x faster than with 12 points, the same or a better optimum.
EXCHANGE_SCREEN_COLLOCATION = 4
# Iteration limit of a screening solve: a start that needs more on the coarse grid ranks as
# not converged (measured: 24-55 iterations on §4.1, 24-48 on the fly-around's good routes,
# 86-250 on the infeasible ring).
SCREEN_MAX_ITER = 80
SCREEN_SHARE = 0.5  # of the plan's iterations left that the screening may spend
DETOUR_POLISH_SHARE = 0.3  # of the polish iterations left that a route's polish may spend (detours)
DIAGNOSIS_SHARE = 0.15  # of the iteration budget that the polish leaves to phase 1
POLISHED_ROUTES = 2  # best screened routes re-solved on the full grid
# The screening whose solves start the exchange stops once its best coarse optimum has been
# reached from this many starts (``_settled``); the starts it left are screened only if every
# polish fails.
SCREEN_AGREE = 3


def _screen_points(st: Structure, exchange: bool = False) -> int:
    """Collocation points of the route screening (a uniform grid: transcription.cover);
    exchange: its solves start the exchange loop."""
    return min(EXCHANGE_SCREEN_COLLOCATION if exchange else SCREEN_COLLOCATION, st.collocation)


def _same_optimum(a: "Attempt", b: "Attempt", n_path: int) -> bool:
    """Two converged attempts of one route at one local optimum: objectives within rel 1e-6
    and path coefficients within 1e-4 of their scale (reached from different guesses)."""
    return (_converged(a) and _converged(b) and a.route == b.route
            and abs(a.objective - b.objective) <= 1e-6 * max(abs(b.objective), 1.0)
            and np.max(np.abs(a.x[:n_path] - b.x[:n_path]))
            <= 1e-4 * max(1.0, float(np.max(np.abs(b.x[:n_path])))))


def _distinct_optima(screen: list, n_path: int) -> list[int]:
    """Indices of the screened attempts, converged ones first by objective, one per local
    optimum (``_same_optimum``: the first in that order stands for it)."""
    order = sorted(range(len(screen)), key=lambda i: (not _converged(screen[i]), screen[i].objective))
    kept: list[int] = []
    for i in order:
        if not any(_same_optimum(screen[i], screen[j], n_path) for j in kept):
            kept.append(i)
    return kept


def _settled(screen: list, n_path: int) -> bool:
    """Whether the best converged optimum of the screening so far has been reached from at
    least SCREEN_AGREE of its starts: the route search has found the dominant basin, and the
    starts left (spread round the straight line, ``spread_order``) would mostly find it again."""
    done = [a for a in screen if _converged(a)]
    if len(done) < SCREEN_AGREE:
        return False
    best = min(done, key=lambda a: a.objective)
    return sum(_same_optimum(a, best, n_path) for a in done) >= SCREEN_AGREE


def relax_scales(rows, required, length: float) -> np.ndarray:
    """Phase 1: the unit of each row's violation (its requirement, at least a small floor in
    its unit); 0 keeps a row hard: depth, since behind the camera there is no image to check."""
    floor = {"fov": 1.0, "occlusion": 0.1, "occlusion_eq19": 1e-3, "collision": 1e-3 * length,
             "visibility": 1e-3 * length, **joint_path.RELAX_FLOORS}
    return np.array([0.0 if r.kind not in floor else max(float(q), floor[r.kind])
                     for r, q in zip(rows, required)])


def _phase_one(st: Structure, values: dict, scales: np.ndarray, xpath: np.ndarray,
               e0: float, clock, until: int | None = None) -> Attempt:
    """Phase 1 from a path guess: maximise the worst margin, each row's shortfall counted in
    units of its scale (the elastic NLP of ``Structure.elastic``, on the screening grid).
    Its x is the path then e, the worst scaled shortfall at the collocation points."""
    return _elastic_solve(clock.built(replace(st, elastic=True, collocation=_screen_points(st))),
                          values, scales, xpath, e0, clock, until=until)


def _elastic_solve(built: Built, values: dict, scales: np.ndarray, xpath: np.ndarray, e0: float,
                   clock, s0: np.ndarray | None = None, until: int | None = None,
                   lbx: np.ndarray | None = None) -> Attempt:
    """One solve of an elastic NLP (``Structure.elastic``) from path xpath and shortfall e0,
    each row's shortfall in units of its scale; until: the plan's iteration mark (_Clock)."""
    vals = {**values, "relax": scales}
    return clock.solved(_solve_once(built, built.params.pack(vals), vals, np.append(xpath, e0),
                                    s0, deadline=clock.deadline, lbx=lbx,
                                    iterations=clock.left(until)))


def _converged(a: "Attempt") -> bool:
    return a.solver_success and a.min_slack >= -1e-6
_LIBC = ctypes.CDLL(None)


@contextmanager
def _c_stdout_silenced():
    """Redirect the process's file descriptor 1 to /dev/null (C libraries write there)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
        yield
    finally:
        _LIBC.fflush(None)  # C stdio buffers when stdout is not a terminal
        os.dup2(saved, 1)
        os.close(saved)


def _solve_start(built: Built, pvec: np.ndarray, values: dict, x0: np.ndarray,
                 deadline: float | None = None, iterations: int | None = None) -> Attempt:
    """Solve from one path guess. sqpmethod is tried from the guess itself (5 iterations,
    ~20 ms on §4.2); when it fails, as it can from infeasible starts (docs/design.md §7), it is
    warm-started by IPOPT on a coarse grid. The attempt's time and iterations count every
    solve made; iterations: at most this many in all, if given."""
    st = built.structure
    first = _solve_once(built, pvec, values, x0, deadline=deadline, iterations=iterations)
    if st.solver != "sqpmethod" or _converged(first):
        return first
    left = None if iterations is None else max(iterations - max(first.iterations, 0), 0)
    coarse = build(replace(st, solver="ipopt", collocation=min(SQP_COARSE_COLLOCATION, st.collocation)))
    warm = _solve_once(coarse, pvec, values, x0, deadline=deadline, iterations=left)
    if left is not None:
        left = max(left - max(warm.iterations, 0), 0)
    second = _solve_once(built, pvec, values, warm.x[: st.shape.size], deadline=deadline,
                         iterations=left)
    return replace(second, solve_time_s=first.solve_time_s + warm.solve_time_s + second.solve_time_s,
                   iterations=sum(max(a.iterations, 0) for a in (first, warm, second)))


@dataclass(frozen=True)
class DenseCheck:
    samples: int
    worst_constraint: str
    worst_margin: float  # report margin minus required (>= 0 satisfied), in the row's unit
    worst_w: float
    satisfied: bool

    def to_dict(self) -> dict:
        return {"samples": self.samples, "worst_constraint": self.worst_constraint,
                "worst_margin": self.worst_margin, "worst_w": self.worst_w,
                "satisfied": self.satisfied}


# From this many samples on, margins are evaluated by numpy (vsplan.vectorized): its cost is
# ~0.5 us per instruction whatever the samples, CasADi's map ~2-15 ns per instruction and sample
# (§4.1 and 24 spheres, 11-15k instructions: even at 100-250 samples, 3-10x faster at 2001).
VECTORIZE_FROM = 200


def _evaluated(fn: ca.Function, vec, args: tuple, n: int) -> np.ndarray:
    """fn's output (rows, n) at n points: by numpy from VECTORIZE_FROM points on (vec: its
    numpy evaluator, or None), else by CasADi's map; each of args is shared or has n columns."""
    if vec is not None and n >= VECTORIZE_FROM:
        return vec(*args)[0]
    return np.array(fn.map(n)(*args)).reshape(-1, n)


def evaluate_margins(built: Built | MarginModel, pvec: np.ndarray, xpath: np.ndarray,
                     w: np.ndarray) -> np.ndarray:
    """Report margins (n_rows, len(w)) of a path at path parameters w."""
    w = np.asarray(w, float).reshape(1, -1)
    n = w.shape[1]
    mm = built if isinstance(built, MarginModel) else margin_model(built.structure)
    if mm.frame_fn is not None and n >= VECTORIZE_FROM:
        # The margins of the path's poses, by the numpy evaluator that pose_margins uses (the
        # scenario's validation has built it already): one evaluator per set of margins.
        frames = _evaluated(mm.frame_fn, mm.frame_vec, (w, xpath, pvec), n)
        return _pose_report(_margin_structure(mm.structure), frames[:9], frames[9:], pvec)
    return _evaluated(mm.margins_fn, mm.margins_vec, (w, xpath, pvec), n)


def _slack(M: np.ndarray, required: np.ndarray) -> np.ndarray:
    """M - required, with required per row (n_rows,) or per row and sample (n_rows, n_w)."""
    return M - (required[:, None] if required.ndim == 1 else required)


def _dense_check(rows, required, M: np.ndarray, w: np.ndarray) -> DenseCheck:
    slack = _slack(M, required)
    i, j = np.unravel_index(int(np.argmin(slack)), slack.shape)
    return DenseCheck(int(len(w)), rows[i].name, float(slack[i, j]), float(w[j]),
                      bool(slack[i, j] >= -1e-9))


def _violations(rows, required, M: np.ndarray, w: np.ndarray, limit: int = 5) -> list[dict]:
    """The most violated rows (report margin below required) with where they are worst."""
    slack = _slack(M, required)
    worst = slack.min(axis=1)
    out = []
    # Finite shortfalls first: -inf (an entity behind the camera, so no image) says less
    # about what blocks the path than the depth or occlusion rows that go with it.
    order = sorted(range(len(worst)), key=lambda i: (np.isinf(worst[i]), worst[i]))
    for i in order[:limit]:
        if worst[i] >= -1e-9:
            break
        j = int(np.argmin(slack[i]))
        out.append({"constraint": rows[i].name, "kind": rows[i].kind, "unit": rows[i].unit,
                    "margin": float(M[i, j]), "required": float(M[i, j] - slack[i, j]),
                    "w": float(w[j])})
    return out


def describe_violation(v: dict) -> str:
    """'occlusion sphere[0]/sphere[1]: -3.1 deg at w≈0.42 (required 0.5)'."""
    return (f"{v['constraint']}: {v['margin']:.3g} {v['unit']} at w≈{v['w']:.2f} "
            f"(required {v['required']:.3g})")


@dataclass(frozen=True)
class Plan:
    """A planned path in F° and its report (docs/design.md §5 'plan')."""

    success: bool
    status: str  # success | infeasible | plan_failed | timeout (the wall-clock safety net)
    message: str
    solver: str
    solver_status: str
    iterations: int
    build_time_s: float
    solve_time_s: float
    objective: float
    degree: tuple  # (rotation, translation); a joint plan: (joint degree,)
    collocation: int
    min_margin: dict  # kind -> min report margin over the dense grid
    margins: dict  # constraint name -> min report margin over the dense grid
    dense_check: DenseCheck | None
    violations: list
    starts: dict
    problem: Problem = field(repr=False)
    x: np.ndarray = field(repr=False)
    length: float = 0.0
    duals: tuple = field(default=(), repr=False)  # (lam_g, lam_x) of x, for warm starts
    pivot: Pivot | None = None  # of the path; None: halfway along the short turn
    end_margins: dict = field(default_factory=dict)  # mode, ramp, rows relaxed near an end
    dense_check_time_s: float = 0.0
    transcription: dict = field(default_factory=dict)  # mode; adaptive: rounds, pairs held
    selection: Selection | None = field(default=None, repr=False)  # adaptive: (w, row) pairs of x
    q_end: np.ndarray | None = field(default=None, repr=False)  # joint path: its end q* (rad)
    # solver iterations of every solve, planner.iteration_budget, the wall-clock limit, and
    # whether it was reached (status timeout unless the plan succeeded)
    budget: dict = field(default_factory=dict)

    # -- sampling the solution on any grid ------------------------------------------------------
    def _joint_params(self) -> dict:
        arm = self.problem.robot
        values = {**arm.values(0), "q_end": self.q_end}
        return {k: ca.DM(np.asarray(values[k], float)) for k, _ in joint_path.layout(arm.shape)}

    def _pose_expr(self, w):
        """(R(w), t(w)) of the plan at w (a number or a CasADi symbol), in F°."""
        if self.problem.robot is not None:
            shape = self.problem.robot.shape
            return joint_path.pose_at(shape, w, ca.DM(self.x[: shape.size]),
                                      self._joint_params())[:2]
        shape, x, q_f, t_f, q_0, R_p = self._path()
        return pose_at(shape, w, x, q_f, t_f, self.length, q_0, R_p)

    def joints(self, w) -> np.ndarray | None:
        """Planned joints q(w) in rad: (n,) for a number w, (len(w), n) for an array;
        q(0) = robot.q_initial. None for a camera plan (no robot in its problem)."""
        if self.problem.robot is None:
            return None
        if np.ndim(w):
            shape, P = self.problem.robot.shape, self._joint_params()
            return joint_path.joints_along(shape, w, self.x[: shape.size], P["q_start"],
                                           P["q_end"])[0]
        return self.joint_rates(w)[0]

    def joint_rates(self, w: float) -> tuple[np.ndarray, np.ndarray]:
        """(q(w), dq/dw(w)), each (n,) in rad (joint plans only; dq/dt = dq/dw dw/dt)."""
        if self.problem.robot is None:
            raise ValueError("a camera plan has no joints (the scenario has no robot)")
        shape = self.problem.robot.shape
        q, dq = joint_path.pose_at(shape, float(w), ca.DM(self.x[: shape.size]),
                                   self._joint_params())[2:]
        return np.array(q).reshape(-1), np.array(dq).reshape(-1)

    def _path(self):
        shape = PathShape(*self.degree)
        pv = self.pivot or geodesic_pivot(self.problem.end.R)
        return (shape, ca.DM(self.x[: shape.size]), ca.DM(pv.q_f), ca.DM(self.problem.end.t),
                ca.DM(pv.q_0), ca.DM(pv.R))

    def pose(self, w: float) -> Pose:
        """Planned camera pose at w (in F°)."""
        R, t = self._pose_expr(float(w))
        return Pose(np.array(R), np.array(t).reshape(3))

    def poses(self, w) -> list[Pose]:
        """Planned camera poses (in F°) at path parameters w (k,): one mapped call."""
        R, t = self.pose_arrays(w)
        return [Pose(R[k], t[k]) for k in range(len(t))]

    def pose_arrays(self, w) -> tuple[np.ndarray, np.ndarray]:
        """(R (k, 3, 3), t (k, 3)) of ``poses`` (F°, scenario lengths), without Pose objects."""
        w = np.asarray(w, float).reshape(1, -1)
        ws = ca.SX.sym("w")
        R, t = self._pose_expr(ws)
        R, t = ca.Function("poses", [ws], [R, t]).map(w.shape[1])(w)
        return np.array(R).reshape(3, -1, 3).transpose(1, 0, 2), np.array(t).T

    def cayley(self, w) -> np.ndarray:
        """The path's own Cayley vector q(w), relative to its pivot rotation (R = R_p Cay(q)):
        (3,) for a number w, (len(w), 3) for an array (one mapped call)."""
        if self.problem.robot is not None:  # of the FK rotation (NaN at a half turn)
            pv = self.pivot or geodesic_pivot(self.problem.end.R)

            def of(pose):
                try:
                    return cayley_from_matrix(pv.R.T @ pose.R)
                except ValueError:
                    return np.full(3, np.nan)
            return np.array([of(p) for p in self.poses(w)]) if np.ndim(w) else of(self.pose(w))
        shape, x, q_f, _, q_0, _ = self._path()
        a, _ = shape.split(x)
        if not np.ndim(w):
            return np.array(cayley_at(float(w), q_f, a, q_0)).reshape(3)
        ws = ca.SX.sym("w")
        w = np.asarray(w, float).reshape(1, -1)
        q = ca.Function("cayley", [ws], [cayley_at(ws, q_f, a, q_0)]).map(w.shape[1])(w)
        return np.array(q).T

    @property
    def feature_functions(self) -> ca.Function:
        """casadi.Function w -> (s_p(w), ds_p/dw(w), camera-frame centres (3, n)) by AD."""
        return _feature_functions(self)

    def features(self, w: float) -> np.ndarray:
        """Planned features s_p(w) (normalized, planning model)."""
        return np.array(self.feature_functions(float(w))[0]).reshape(-1)

    def dfeatures_dw(self, w: float) -> np.ndarray:
        """ds_p/dw at w, by AD (the paper's printed derivatives are partly wrong)."""
        return np.array(self.feature_functions(float(w))[1]).reshape(-1)

    def centers_cam(self, w: float) -> np.ndarray:
        """Planned camera-frame centres (n, 3) of the target entities at w."""
        return np.array(self.feature_functions(float(w))[2]).T

    def to_dict(self) -> dict:
        return {
            "solver": self.solver, "solver_status": self.solver_status, "success": self.success,
            "status": self.status, "message": self.message,
            "iterations": self.iterations, "build_time_s": self.build_time_s,
            "solve_time_s": self.solve_time_s, "objective": self.objective,
            "degree": ({"rotation": self.degree[0], "translation": self.degree[1]}
                       if self.problem.robot is None else {"joints": self.degree[0]}),
            "collocation": self.collocation, "min_margin": self.min_margin,
            "margins": self.margins,
            "dense_check": self.dense_check.to_dict() if self.dense_check else None,
            "dense_check_time_s": self.dense_check_time_s,
            "violations": self.violations, "starts": self.starts,
            "pivot": (self.pivot or geodesic_pivot(self.problem.end.R)).to_dict(),
            "end_margins": self.end_margins, "transcription": self.transcription,
            "budget": self.budget,
            **({"joint_path": self.problem.robot.to_dict(self.q_end)}
               if self.problem.robot is not None else {}),
        }


def _feature_functions(plan: Plan) -> ca.Function:
    w = ca.SX.sym("w")
    R, t = plan._pose_expr(w)
    tgt = plan.problem.target
    C = ca.horzcat(*[ca.mtimes(R.T, ca.DM(c) - t) for c in tgt.centers])
    s = stacked_feature_expr(tgt, [C[:, i] for i in range(C.shape[1])], tgt.radii)
    return ca.Function("planned_features", [w], [s, ca.jacobian(s, w), C])


def _holds(clock, built: Built | MarginModel, pvec, req_dense, a: Attempt, dense_w) -> bool:
    """Converged, and the plan's own dense check holds (the required margins, not the NLP's
    inflated ones; on built's margin functions)."""
    return _converged(a) and _dense_check(built.rows, req_dense, clock.margins(
        built, pvec, a.x[:built.structure.shape.size], dense_w), dense_w).satisfied


# A joint path starts from the free-camera plan followed by the arm (joint_path.arm_problem),
# which holds the scene's image margins; the joint plan presses against the same rows, and
# held only at the cover's 6 points they sagged 35-85 px between them after round 0 (§4.2 +
# Panda, 6 mounts: 7-10 rounds, 171-233 iterations). Round 0 also holds each row that the
# start nearly binds (margin below twice its NLP requirement somewhere) at BOTTLENECK_POINTS
# evenly spaced points: 4-6 rounds, 92-131 iterations. Not with separating planes: on §4.1 + UR5
# and + Panda the rounds then hopped between optima (12 rounds, up to 970 iterations, or
# plan_failed; docs/performance.md, #15 session 8).
BOTTLENECK_POINTS = 12


def _round_zero(st: Structure, values: dict, n_rows: int, slack) -> Selection:
    """The exchange's round 0 from a path guess, slack() its dense slack (n_rows, samples)
    against the NLP requirement: the cover, and for a joint path started from the free-camera
    plan, without separating planes, the rows it nearly binds at BOTTLENECK_POINTS more points."""
    sel = transcription.cover(n_rows)
    if not (isinstance(st.shape, JointShape) and len(values.get("guesses", ()))
            and n_separators(st) == 0):
        return sel
    req = np.asarray(values["req"], float).reshape(-1)
    grid = np.arange(1, BOTTLENECK_POINTS + 1) / (BOTTLENECK_POINTS + 1)
    near = np.flatnonzero(slack().min(axis=1) < req)
    return transcription.add_pairs(sel, [(int(i), float(w)) for i in near for w in grid])


def _elastic_round(b: Built, sel: Selection, clock, values: dict, required: np.ndarray,
                   xp: np.ndarray, s0: np.ndarray, solve, route: int, until: int | None,
                   failed: Attempt) -> Attempt:
    """An exchange round whose solves failed (the last one: failed), from the previous round's
    path xp and separators s0: the elastic NLP of its selection (``Structure.elastic``) with
    e >= 0, min e + ELASTIC_LENGTH_WEIGHT length with every relaxable row held at its
    requirement less e times its scale, an exact l-inf penalty whose start holds every
    relaxable row at the held pairs (so IPOPT seldom needs its restoration phase). Where it
    reaches e = 0 the round's NLP is re-solved from its path: that attempt, with the elastic
    solve's iterations and time added; else `failed` with only the elastic solve's (the caller
    sums the round's tries)."""
    st = b.structure
    n = st.shape.size
    scales = relax_scales(b.rows, required, float(values["length"]))
    w = np.asarray(sel.w, float)
    held = np.zeros((len(b.rows), len(w)), bool)
    for j, rows in enumerate(sel.rows):
        held[list(rows), j] = True
    req = ramped_requirement(values["req"], values["req_start"], values["req_end"], w)
    short = (req - clock.margins(b, b.params.pack(values), xp, w)) / np.where(
        scales > 0, scales, np.inf)[:, None]
    # e starts at the worst scaled shortfall of the held pairs (as phase 1's start)
    e0 = 1.05 * max(0.0, float(np.max(short, initial=0.0, where=held & np.isfinite(short)))) + 0.1
    eb = clock.built(replace(st, elastic=True), sel)
    lbx = np.full(eb.n_x, -np.inf)
    lbx[n] = 0.0
    el = _elastic_solve(eb, values, scales, xp, e0, clock, s0, until, lbx)
    if el.solver_success and el.x[n] <= 1e-6:
        out = solve(b, route, el.x[:n], el.x[n + 1:])
        return replace(out, iterations=el.iterations + out.iterations,
                       solve_time_s=el.solve_time_s + out.solve_time_s)
    return replace(failed, iterations=el.iterations, solve_time_s=el.solve_time_s)


def _exchange(st: Structure, route: int, x0, solve, clock, pvec, values, required, req_dense,
              dense_w, warm: Plan | None = None, until: int | None = None,
              screened: Attempt | None = None, sqp: bool = False) -> Attempt:
    """The adaptive transcription (vsplan.transcription.exchange) from path guess x0: each
    round's NLP holds the selected (w, row) pairs and is re-solved from the previous solution
    (primal, separators and multipliers; cold from the same point if that fails, then
    elastically, `_elastic_round`). warm: an
    adaptive plan of a nearby problem, whose pairs, separators and multipliers start round 0.
    screened: a converged solve on the screening grid (every row at its points), which is
    round 0 instead of a solve on the coarse cover. st: the plan's structure (each round
    builds its own NLP; the dense checks use the margin model). until: the plan's iteration
    mark at which the loop stops (``_Clock``; solve stops its solves there itself). sqp:
    rounds without separating planes tried by sqpmethod first (planner.sqp_rounds)."""
    model = margin_model(st)
    n_path, n_sep, m = st.shape.size, n_separators(st), model.m
    sqp_rounds = (sqp and st.solver == "ipopt" and n_sep == 0
                  and not isinstance(st.shape, JointShape))
    current = {}  # "rows": the NLP rows the previous round held (Built.rows_index)
    solved: list[tuple[Attempt, Selection, int]] = []  # the converged rounds, and their index
    calls = 0  # solve_sel calls: a converged round's index

    def sqp_built(sel: Selection, cap: int) -> Built:
        """The round's NLP for sqpmethod, with SQP_ROUND's tolerances and at most cap iterations."""
        q = clock.built(replace(st, solver="sqpmethod", collocation=len(sel.w)), sel)
        return replace(q, options={**q.options, **SQP_ROUND,
                                   "max_iter": min(cap, q.options["max_iter"])})

    def solve_sel(sel: Selection, previous):
        nonlocal calls
        if previous is None and screened is not None:
            # the screening's solve is round 0: no NLP of its own, only the rows it held
            current["rows"] = _selected(sel, model.layout, m, st.n_path, n_sep)[0]
            calls += 1
            solved.append((screened, sel, 0))
            return screened, True, 0.0
        t0 = time.perf_counter()
        b = clock.built(replace(st, collocation=len(sel.w)), sel)
        build_s = time.perf_counter() - t0
        if previous is None and warm is not None:
            a = solve(b, route, x0, warm.x[n_path:], warm.duals)
        elif previous is None:
            tries = []
            if sqp_rounds:  # SQP from the guess first (planner.sqp_rounds), IPOPT where it fails
                tries.append(solve(sqp_built(sel, SQP_ROUND_ZERO_MAX_ITER), route, x0,
                                   np.zeros(0)))
            if not tries or not _converged(tries[-1]):
                # not for joint paths: on §4.2 + Panda (scripts/bench_joints.py, mount 1) round 0
                # took 1125 iterations and the 30 s safety net with them, 130 without
                tries.append(solve(replace(b, options={**b.options, "ipopt": {
                    **b.options["ipopt"], **_IPOPT_COLD_ROUND}})
                    if st.solver == "ipopt" and not isinstance(st.shape, JointShape) else b,
                    route, x0))
            a = replace(tries[-1], iterations=sum(t.iterations for t in tries),
                        solve_time_s=sum(t.solve_time_s for t in tries))
        else:
            pa, psel = previous
            xp = pa.x[:n_path]
            S = _initial_separators(b, values, xp).reshape(len(sel.w), 4 * n_sep) if n_sep else None
            lam_x = np.zeros(b.n_x)
            lam_x[:n_path] = pa.duals[1][:n_path]
            where = {w: j for j, w in enumerate(psel.w)}
            for j, w in enumerate(sel.w):
                if n_sep and w in where:
                    i = where[w]
                    S[j] = pa.x[n_path + 4 * n_sep * i:n_path + 4 * n_sep * (i + 1)]
                    lam_x[n_path + 4 * n_sep * j:n_path + 4 * n_sep * (j + 1)] = \
                        pa.duals[1][n_path + 4 * n_sep * i:n_path + 4 * n_sep * (i + 1)]
            # each held (point, NLP row) keeps its multiplier of the previous round, new ones 0
            prev, rows_k = np.asarray(current["rows"]), np.asarray(b.rows_index)
            order = np.argsort(prev)
            j_prev = np.array([where.get(w, -1) for w in sel.w])[rows_k // m]
            key = j_prev * m + rows_k % m  # the row's index in the previous round's point-major G
            pos = order[np.minimum(np.searchsorted(prev[order], key), len(prev) - 1)]
            lam_g = np.where((j_prev >= 0) & (prev[pos] == key), pa.duals[0][pos], 0.0)
            s0 = S.reshape(-1) if n_sep else np.zeros(0)
            tries = []
            if sqp_rounds:  # SQP first (planner.sqp_rounds), IPOPT where it does not converge
                tries.append(solve(sqp_built(sel, SQP_ROUND["max_iter"]), route, xp, s0,
                                   (lam_g, lam_x)))
            if not tries or not _converged(tries[-1]):
                tries.append(solve(b, route, xp, s0, (lam_g, lam_x), push=EXCHANGE_PUSH))
                t = tries[-1]
                if t.solver_status == "Maximum_Iterations_Exceeded" and np.all(np.isfinite(t.x)):
                    # Stopped at WARM_MAX_ITER, not failed: go on once from its own iterate. A
                    # cold re-solve from xp often left the route for another optimum, and the
                    # rounds after it hopped between routes (docs/design.md §7).
                    tries.append(solve(b, route, t.x[:n_path], t.x[n_path:], t.duals,
                                       push=EXCHANGE_PUSH))
            if not _converged(tries[-1]):
                tries.append(solve(b, route, xp, s0))
            if not _converged(tries[-1]) and not clock.out(until):
                # The cold re-solve too: IPOPT's restoration phase can end at a local
                # infeasibility of a feasible round (docs/performance.md, session 8). Not
                # once the budget is spent: the elastic NLP's build and derivation cost.
                tries.append(_elastic_round(b, sel, clock, values, required, xp, s0, solve,
                                            route, until, tries[-1]))
            # the round's log counts every try
            a = replace(tries[-1], iterations=sum(t.iterations for t in tries),
                        solve_time_s=sum(t.solve_time_s for t in tries))
        current["rows"] = b.rows_index
        calls += 1
        if _converged(a):
            solved.append((a, sel, calls - 1))
        return a, _converged(a), build_s

    # Against the NLP's own requirement (inflated, capped near the ends), see transcription.
    req_nlp = ramped_requirement(values["req"], values["req_start"], values["req_end"], dense_w)

    def check(a: Attempt, idx: np.ndarray) -> np.ndarray:
        return _slack(clock.margins(model, pvec, a.x[:n_path], dense_w[idx]), req_nlp[:, idx])

    gap = np.asarray(values["req"], float).reshape(-1) - required
    start = (warm.selection if warm is not None else screened.selection if screened is not None
             else _round_zero(st, values, len(model.rows), lambda: check(
                 Attempt(x0, 0.0, "", True, 0, 0.0, 0.0), np.arange(len(dense_w)))))
    a, sel, rounds = transcription.exchange(start, solve_sel, check, gap, dense_w,
                                            out_of_time=lambda: clock.out(until))

    def holds(r: Attempt) -> bool:
        return _holds(clock, model, pvec, req_dense, r, dense_w)

    kept = len(rounds) - 1
    if not holds(a):
        # The loop ended on time, rounds or a failed solve before its own stop test: the
        # shortest earlier round that passes the plan's dense check is a plan (else the
        # planner falls back to the uniform grid).
        held = [r for r in solved if r[0] is not a and holds(r[0])]
        if held:
            a, sel, kept = min(held, key=lambda r: r[0].objective)
    info = {"mode": "adaptive", "rounds": len(rounds), "points": len(sel.w), "pairs": sel.pairs,
            "uniform_pairs": st.collocation * len(model.rows), "kept_round": kept,
            "round_log": [r.to_dict() for r in rounds]}
    return replace(a, transcription=info, selection=sel)


def route_pivots(R_end) -> list[Pivot]:
    """Pivots of the turns tried: the short way, and from BOTH_WAYS_DEG on also the other way
    (at 180 deg both are geodesics, and either may be the one that keeps the target in view)."""
    short = geodesic_pivot(R_end)
    if np.degrees(rotation_angle(np.asarray(R_end, float))) < BOTH_WAYS_DEG:
        return [short]
    return [short, geodesic_pivot(R_end, long_way=True)]


# Solver statuses of a solve stopped by the wall clock or IPOPT's CPU-time limit.
_TIME_STATUSES = ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")


class _Clock:
    """Seconds spent building, solving and checking, summed over everything a plan does, and
    the plan's budget: its solver iterations (every solve's, summed), which decide where the plan
    stops and so its verdict on any machine, and the wall-clock safety net (deadline, a
    time.perf_counter() value): a plan that reaches it has timed out (``timed_out``).

    A mark is an iteration count of the plan at which a part of it must stop (None: the
    budget): a solve started before it may spend the iterations left (``left``)."""

    def __init__(self, budget: int | float = np.inf, deadline: float = np.inf):
        self.build = self.solve = self.check = 0.0
        self.iterations = 0
        self.budget, self.deadline = budget, deadline
        self.timed_out = False
        self._last: dict = {}  # a few recent dense evaluations: the same path is checked twice

    def mark(self, share: float, until: int | None = None) -> int:
        """The mark of a part that may spend `share` of the iterations left before `until`."""
        end = self.budget if until is None else until
        return self.iterations + int(share * max(end - self.iterations, 0))

    def left(self, until: int | None = None) -> int | None:
        """Solver iterations a solve may spend before mark `until` (None: unbounded)."""
        end = self.budget if until is None else until
        return None if end == np.inf else int(max(end - self.iterations, 0))

    def out(self, until: int | None = None) -> bool:
        """Whether the plan is at mark `until`, or past its wall-clock deadline (a timeout)."""
        if time.perf_counter() > self.deadline:
            self.timed_out = True
            return True
        return self.iterations >= (self.budget if until is None else until)

    def model(self, st: Structure) -> MarginModel:
        t0 = time.perf_counter()
        out = margin_model(st)
        self.build += time.perf_counter() - t0
        return out

    def built(self, st: Structure, sel: Selection | None = None) -> Built:
        t0 = time.perf_counter()
        out = build(st, sel)
        self.build += time.perf_counter() - t0
        return out

    def solved(self, attempt: Attempt) -> Attempt:
        self.solve += attempt.solve_time_s
        self.iterations += max(attempt.iterations, 0)
        self.timed_out |= attempt.solver_status in _TIME_STATUSES
        return attempt

    def margins(self, built: Built | MarginModel, pvec, xpath, w) -> np.ndarray:
        key = (id(built.margins_fn), *(np.asarray(v, float).tobytes() for v in (pvec, xpath, w)))
        if key in self._last:
            return self._last[key]
        t0 = time.perf_counter()
        out = evaluate_margins(built, pvec, xpath, w)
        self.check += time.perf_counter() - t0
        if len(self._last) >= 4:
            self._last.pop(next(iter(self._last)))
        self._last[key] = out
        return out


def _end_report(rows, required, ends: np.ndarray, mode: str) -> dict:
    """result.json 'end_margins': the rows whose end value is below the requirement, which the
    plan requires only up to that value near that end (mode ramp)."""
    relaxed = []
    for i, row in enumerate(rows):
        for j, which in enumerate(("start", "end")):
            if ends[i, j] < required[i]:
                relaxed.append({"constraint": row.name, "kind": row.kind, "unit": row.unit,
                                "end": which, "value": float(ends[i, j]),
                                "required": float(required[i])})
    return {"mode": mode, "ramp_width_w": END_RAMP, "relaxed": relaxed}


def _end_message(report: dict) -> str:
    if not report["relaxed"]:
        return ""
    v = report["relaxed"][0]
    more = len(report["relaxed"]) - 1
    return (f"; near the {v['end']} the requirement ramps from the end pose's own margin "
            f"({v['constraint']} {v['value']:.3g} {v['unit']}, required {v['required']:.3g}"
            + (f"; {more} more" if more else "") + f") to the full one by {END_RAMP:g} of w")


def plan_path(problem: Problem, solver: str | None = None, n_starts: int | None = None,
              dense_samples: int | None = None, progress=None, warm_start: Plan | None = None,
              straight_line: bool = True) -> Plan:
    """Plan a path for a problem in F°: multi-start solve, dense check, refinement.

    warm_start: a plan of a nearby problem (a re-plan in a loop, a campaign neighbour). Its
    path, separators and multipliers start one solve; the route search runs only if that
    solve fails. Its result is still densely checked like any other. straight_line=False
    skips returning the straight line when it holds (benchmarks time the solves)."""
    cfg = problem.config
    st = _structure(problem, solver=solver)
    if st.solver == "sqpmethod" and n_separators(st) > 0:
        # Measured on §4.1: from IPOPT's coarse warm start, sqpmethod + qpOASES ends in
        # Search_Direction_Becomes_Too_Small after 10-140 s, with or without visibility planes.
        raise ValueError("planner.solver: sqpmethod cannot plan scenes with box obstacles or "
                         "the visibility constraint (its QPs over the separating-plane "
                         "variables fail); use solver: ipopt")
    dense_w = np.linspace(0.0, 1.0, int(dense_samples or cfg.dense_samples))
    # The iteration budget decides where the plan stops; the wall-clock limit (build and
    # refinement included) is a safety net whose end is a timeout (docs/design.md §7).
    deadline = time.perf_counter() + cfg.max_cpu_time
    clock = _Clock(cfg.iteration_budget, deadline)
    # The solver (and the derivatives it needs) is built only when a solve is needed: the end
    # poses and the straight line are checked on the margin functions alone.
    model, built = clock.model(st), None
    rows = model.rows

    def uniform() -> Built:
        """The NLP on st's uniform grid, built on first use: an adaptive plan needs it only
        for its fallback (its rounds build their own, its dense checks use the margin model)."""
        nonlocal built
        if built is None or built.structure != st:
            built = clock.built(st)
        return built
    required = required_margins(rows, cfg.margins)
    degree = ((cfg.degree_rotation, cfg.degree_translation) if problem.robot is None
              else (problem.robot.shape.degree,))  # a joint plan: its joint polynomials'
    zero = np.zeros(st.shape.size)
    # The ends are fixed (the same for every pivot): a violation there cannot be repaired by any
    # path (issue #5). Strict: every requirement; otherwise the hard limits (margin 0: in front,
    # inside the image, no overlap, no collision), and near an end whose margin is below the
    # requirement the plan asks only for that margin, ramping to the full one (issue #16).
    ends = clock.margins(model, model.params.pack(_param_values(problem, st)), zero,
                         np.array([0.0, 1.0]))
    # Joint speeds at the ends depend on the path (dq/dw), not on the end poses.
    ends[[row.kind == "joint_speed" for row in rows]] = np.inf
    strict = cfg.end_margins == "strict"
    end_report = _end_report(rows, required, ends, cfg.end_margins) if not strict else \
        {"mode": "strict", "ramp_width_w": 0.0, "relaxed": []}
    # A joint path's routes are its end joints q* (the pivot does not enter its pose).
    pivots = (route_pivots(problem.end.R) if problem.robot is None
              else [geodesic_pivot(problem.end.R)] * len(problem.robot.q_ends))
    values = [_param_values(problem, st, pv, ends, route=k) for k, pv in enumerate(pivots)]
    pvecs = [model.params.pack(v) for v in values]
    capped = np.minimum(required[:, None], ends)
    req_dense = ramped_requirement(required, capped[:, 0], capped[:, 1], dense_w)

    def spent() -> str:
        """Why a failing plan stopped searching, when it is its budget or the time limit."""
        if clock.timed_out:
            return (f"; stopped: the wall-clock limit planner.max_cpu_time = "
                    f"{cfg.max_cpu_time:g} s was reached (a timeout)")
        return (f"; stopped: planner.iteration_budget = {cfg.iteration_budget} solver "
                f"iterations spent" if clock.iterations >= cfg.iteration_budget else "")

    def solve(b: Built, route: int, x0, s0=None, duals=(), until: int | None = None,
              push: float | None = None) -> Attempt:
        """One solve of b from x0, stopped at the iteration mark until (default the budget)."""
        cap = clock.left(until)
        a = _solve_start(b, pvecs[route], values[route], x0, deadline, cap) \
            if s0 is None and not duals else \
            _solve_once(b, pvecs[route], values[route], x0, s0, duals, deadline, push,
                        iterations=cap)
        a = replace(a, route=route)
        return clock.solved(a)

    # The polish leaves a share of the budget to phase 1, which names what blocks.
    polish_until = int((1.0 - DIAGNOSIS_SHARE) * cfg.iteration_budget)

    def polish(route: int, x0, warm: Plan | None = None, screened: Attempt | None = None,
               share: float = 1.0) -> Attempt:
        """A solve on the full transcription: N uniform points from path guess x0, or the
        exchange loop from x0 or from a converged screening solve (its round 0); share: of
        the polish iterations left that it may spend."""
        until = clock.mark(share, polish_until)
        if cfg.transcription == "uniform":
            return solve(uniform(), route, x0, until=until)
        return _exchange(st, route, x0, lambda *a, **k: solve(*a, until=until, **k), clock,
                         pvecs[route], values[route], required, req_dense, dense_w, warm,
                         until, screened, cfg.sqp_rounds)

    def make(success, status, message, best: Attempt | None, M, dense, viol, starts, N):
        if not success:
            # A verdict reached after the wall clock cut a solve or the search proves nothing
            # and would differ on another machine: a timeout (the budget decides otherwise).
            status = "timeout" if clock.timed_out else status
            message += "" if "; stopped: " in message else spent()
        x = best.x if best is not None else zero
        mins = M.min(axis=1) if M is not None else np.full(len(rows), np.nan)
        by_kind = {}
        for row, v in zip(rows, mins):
            by_kind[row.kind] = min(by_kind.get(row.kind, np.inf), float(v))
        route = best.route if best is not None else 0
        return Plan(
            success=success, status=status, message=message + (_end_message(end_report) if success else ""),
            solver=st.solver, solver_status=best.solver_status if best else "not_run",
            iterations=best.iterations if best else 0, build_time_s=clock.build,
            solve_time_s=clock.solve,
            objective=best.objective if best else float("nan"), degree=degree, collocation=N,
            min_margin=by_kind, margins={r.name: float(v) for r, v in zip(rows, mins)},
            dense_check=dense, violations=viol, starts=starts,
            problem=problem, x=x, length=float(values[route]["length"]),
            duals=best.duals if best is not None and (
                best.selection is not None or built is not None and len(best.x) == built.n_x) else (),
            pivot=pivots[route], end_margins=end_report, dense_check_time_s=clock.check,
            transcription=(best.transcription if best is not None and best.transcription
                           else {"mode": "uniform", "points": N, "pairs": N * len(rows)}),
            selection=best.selection if best is not None else None,
            q_end=None if problem.robot is None else np.asarray(values[route]["q_end"], float),
            budget={"iterations": clock.iterations, "iteration_budget": cfg.iteration_budget,
                    "max_cpu_time_s": cfg.max_cpu_time, "timed_out": clock.timed_out},
        )

    length = float(values[0]["length"])
    scales = relax_scales(rows, required, length)

    def scaled(M: np.ndarray, cols=slice(None)) -> np.ndarray:
        """Each row's worst shortfall in units of its phase-1 scale (-inf: a hard row fails)."""
        sl = (M - req_dense[:, cols]).min(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(scales > 0, sl / np.where(scales > 0, scales, 1.0),
                           np.where(sl < -1e-9, -np.inf, np.inf))
        return np.where(np.isnan(out), -np.inf, out)

    def diagnose(tried: list, why: str, info: dict):
        """(infeasible Plan or None, (route, path) to polish from or None) by phase 1 from the
        least violated of the attempts tried; why, info: what was tried, for the verdict."""
        worst = [scaled(clock.margins(model, pvecs[a.route], a.x[: st.shape.size], dense_w[sub]),
                        sub).min() for a in tried]
        i = int(np.argmax(worst))
        a = tried[i]
        e0 = 1.05 * max(0.0, -worst[i]) + 0.1 if np.isfinite(worst[i]) else 1.0
        ph = replace(_phase_one(st, values[a.route], scales, a.x[: st.shape.size], e0, clock),
                     route=a.route)
        xp = ph.x[: st.shape.size]
        M = clock.margins(model, pvecs[a.route], xp, dense_w)
        dense = _dense_check(rows, req_dense, M, dense_w)
        e = float(ph.x[st.shape.size])
        if dense.satisfied or (ph.solver_success and e <= 0):
            return None, (a.route, xp)
        if not ph.solver_success or not np.isfinite(e):
            return None, None
        by = dict(zip((r.name for r in rows), scaled(M)))  # worst first, in units of scale
        viol = sorted(_violations(rows, req_dense, M, dense_w, limit=len(rows)),
                      key=lambda v: by[v["constraint"]])
        worst = min(by.values())
        viol = [v for v in viol if by[v["constraint"]] <= 0.5 * worst][:5] or viol[:5]
        info = {**info, "phase_one": {"worst_scaled_shortfall": e, "solver_status": ph.solver_status,
                                      "iterations": ph.iterations, "points": _screen_points(st)}}
        msg = (f"no feasible path found from {info['tried']} start(s){why}, and the path that "
               f"maximises the worst margin (phase 1) still violates "
               + "; ".join(describe_violation(v) for v in viol[:3]))
        return make(False, "infeasible", msg, ph, M, dense, viol, info, st.collocation), None

    hard = required if strict else np.zeros(len(rows))
    end_viol = _violations(rows, hard, ends, np.array([0.0, 1.0]), limit=len(rows))
    if end_viol:
        # The worst row of each kind first: a camera inside an obstacle also hides the target.
        firsts = []
        for v in end_viol:
            if all(u["kind"] != v["kind"] for u in firsts):
                firsts.append(v)
        end_viol = (firsts + [v for v in end_viol if v not in firsts])[:5]
        msg = "boundary pose violates " + "; ".join(describe_violation(v) for v in end_viol[:3])
        if not strict:
            msg += " (hard limits)"
        return make(False, "infeasible", msg, None, None, None, end_viol, {"tried": 0}, st.collocation)

    # The straight line (all coefficients zero) minimises the length objective over all
    # paths with these ends (linear interpolation minimises the integral of |q'|^2 in the
    # pivot's chart), so when it passes the dense check it is the optimum and no solve is needed.
    # A violation on every 20th sample already rules the line out, without the whole grid.
    # sorted(set()) rather than np.unique, whose first call imports numpy.ma (~10 ms)
    sub = np.array(sorted(set(np.linspace(0, len(dense_w) - 1,
                                          max(2, len(dense_w) // 20)).round().astype(int).tolist())))
    for route, v in enumerate(values if straight_line else ()):
        M = clock.margins(model, pvecs[route], zero, dense_w[sub])
        if not _dense_check(rows, req_dense[:, sub], M, dense_w[sub]).satisfied:
            continue
        M = clock.margins(model, pvecs[route], zero, dense_w)
        dense = _dense_check(rows, req_dense, M, dense_w)
        if dense.satisfied:
            dq = np.asarray(v["q_f"]) - np.asarray(v["q_0"])
            t_f = np.asarray(v["t_f"])
            length_cost = float(dq @ dq + t_f @ t_f / float(v["length"]) ** 2)
            if problem.robot is not None:  # the joint straight line: |q* - q°|^2
                length_cost = float(np.sum((np.asarray(v["q_end"]) - v["q_start"]) ** 2))
            line = Attempt(zero.copy(), length_cost if st.objective == "length" else 0.0,
                           "not_run: straight line feasible (optimal)", True, 0, 0.0, float("nan"),
                           route=route, transcription={"mode": cfg.transcription, "rounds": 0,
                                                       "points": 0, "pairs": 0})
            return make(True, "success", "straight line verified densely (optimal, no solve needed)",
                        line, M, dense, [], {"tried": 0, "straight_line": True}, st.collocation)

    given = n_starts is not None
    n_starts = int(n_starts if n_starts is not None else (cfg.starts if problem.obstacles else 1))
    attempts: list[Attempt] = []
    # Large turns also start from an orbit round the target (the straight line of a fly-around
    # passes through or beside the target with the target out of view, issue #16).
    orbit = pivots[0].turn_deg >= ORBIT_GUESS_DEG
    # The starts of the route search, the routes' first guesses first (both ways of a large turn).
    guesses = [initial_guesses(st, values[k], n_starts, orbit) for k in range(len(pivots))]
    candidates = _interleaved(guesses)
    # Without obstacles the route search screens the routes' first guesses only; when every
    # polish of them fails, it screens the detours of planner.starts too (below).
    detours = not given and not problem.obstacles and len(candidates) > 1 and cfg.starts > n_starts
    routes: list = []  # (route, guess) of each attempt, aligned with attempts
    screen = []
    warm = None
    # With obstacles the adaptive polish goes on from the route's screening solve (below).
    seeds_exchange = cfg.transcription == "adaptive" and bool(problem.obstacles)
    if warm_start is not None and warm_start.success and len(warm_start.x) >= st.shape.size:
        xw = np.asarray(warm_start.x, float)
        # The warm plan's direction of turn, if this problem offers it.
        way = warm_start.pivot.long_way if warm_start.pivot is not None else False
        k = next((k for k, pv in enumerate(pivots) if pv.long_way == way), 0)
        if cfg.transcription == "adaptive":
            # The warm plan's pairs, separators and multipliers start the exchange (when it
            # was adaptive too and had duals), else its path alone.
            ok = warm_start.selection is not None and bool(warm_start.duals)
            warm = polish(k, xw[: st.shape.size], warm_start if ok else None)
        else:
            same = len(xw) == uniform().n_x  # same structure: separators and multipliers carry over
            warm = solve(uniform(), k, xw[: st.shape.size], xw[st.shape.size:] if same else None,
                         warm_start.duals if same else ())
    if warm is not None and _converged(warm):
        attempts, routes = [warm], [(warm.route, xw[: st.shape.size])]
    else:
        n_path = st.shape.size

        def polish_all(items: list, share: float = 1.0):
            """Polish (route, guess, screening solve or None) items, best first, each polish
            spending at most share of the iterations left: with obstacles
            from the route's original guess (from the coarse optimum, §4.1 without the
            visibility constraint polished to 1.817 instead of 1.503: the coarse path cuts a
            corner of the box between its points), without obstacles from the coarse optimum
            (the fly-around took 284-295 iterations from the guesses on the full grid)."""
            for k, x0, sa in items:
                if attempts and clock.out():
                    break
                done = [a for a in attempts if _converged(a)]
                # The coarse grid holds the margins at fewer points, so a coarse optimum is
                # about a lower bound of its route's polished objective: a route whose coarse
                # optimum is already worse than a polished plan is not polished. A route whose
                # screening did not converge is (from its guess): on a generated 143 deg scene
                # that found 3.638 where the one converged route polished to 4.407.
                if done and sa is not None and sa.objective >= min(a.objective for a in done):
                    continue
                xc = None if sa is None else sa.x[:n_path]
                first, second = (x0, xc) if problem.obstacles or xc is None else (xc, x0)
                # With obstacles (first is x0) the exchange goes on from the screening's own
                # solve, so it keeps the screened route (from the guess on its 6-point cover, a
                # generated scene's path went round the box the other way: 0.718 vs 0.672).
                attempts.append(polish(k, first, screened=sa if seeds_exchange else None,
                                       share=share))
                routes.append((k, x0))
                if not _converged(attempts[-1]) and second is not None:
                    attempts[-1] = polish(k, second, share=share)

        if len(candidates) > 1 or seeds_exchange:
            coarse = clock.built(replace(st, collocation=_screen_points(st, seeds_exchange),
                                         max_iter=min(SCREEN_MAX_ITER, st.max_iter)))
            # A screening solve holds every row at the coarse grid's points (its selection).
            cover = transcription.cover(len(rows), len(coarse.grid))
        if len(candidates) == 1 and seeds_exchange:
            # One start with obstacles (a joint path: the followed free-camera plan): its
            # screening solve is the exchange's round 0 as a screened route's is, when it
            # converges; else the exchange starts from the guess on its cover (§4.1 + UR5, 6
            # mounts: 249-434 iterations and a uniform fallback -> 71-94, docs/performance.md).
            k, x0 = candidates[0]
            screen.append(solve(coarse, k, x0, until=clock.mark(SCREEN_SHARE)))
            polish_all([(k, x0, replace(screen[0], selection=cover)
                         if _converged(screen[0]) else None)])
        elif len(candidates) > 1:
            # Route search, coarse to fine: the starts are solved on a coarse grid (cheap), and
            # only the best coarse routes are polished on the full grid (docs/design.md §7,
            # issue #10). The screening stops early once it has settled (``_settled``).

            def screen_more(early: bool) -> None:
                """Screen the starts not screened yet, in order, until settled (early) or out
                of its share: the screening may spend half of the iterations left, so that the
                polish has its turn."""
                until = clock.mark(SCREEN_SHARE)
                for k, x0 in candidates[len(screen):]:
                    if screen and (clock.out(until) or early and _settled(screen, n_path)):
                        break
                    screen.append(solve(coarse, k, x0, until=until))

            def from_screen(indices) -> list:
                return [(*candidates[i], replace(screen[i], selection=cover)
                         if _converged(screen[i]) else None) for i in indices]

            # Only where the polish goes on from the screening's own solve (adaptive, with
            # obstacles) does its optimum decide the route; a polish from the route's guess
            # (uniform) can land elsewhere (§4.1 uniform at N = 25: from the guesses of the
            # first 5 starts 1.5027, from those of all 8 1.4993), so that screening runs all.
            screen_more(early=seeds_exchange)
            if not any(map(_converged, screen)):
                # No start converged on the coarse grid: phase 1 from the least violated one
                # either finds a path that holds (the polish starts there) or names what blocks.
                verdict, start = diagnose(screen, ": none converged on the coarse grid", {
                    "tried": len(screen), "converged": 0, "polished": 0, "objective_min": None,
                    "objective_max": None, "screen_time_s": sum(b.solve_time_s for b in screen),
                    "warm_start": None, "turns_deg": [pv.turn_deg for pv in pivots]})
                if verdict is not None:
                    return verdict
                if start is not None:
                    polish_all([(*start, None)])
            else:
                tried = _distinct_optima(screen, n_path)[:POLISHED_ROUTES]
                # Without obstacles a failing route leaves time for the detours (below).
                polish_all(from_screen(tried), DETOUR_POLISH_SHARE if detours else 1.0)
                n_first = len(screen)
                if detours and not any(map(_converged, attempts)):
                    # Without obstacles only the routes' first guesses were screened, and every
                    # polish failed: the detours round the straight line too (session 8: a 180
                    # deg sweep run failed from its 4 first guesses and planned from a detour).
                    candidates += _interleaved([initial_guesses(st, values[k], cfg.starts, orbit)
                                                [len(g):] for k, g in enumerate(guesses)])
                if n_first < len(candidates) and not any(map(_converged, attempts)) \
                        and not clock.out():
                    # The screening settled early and its routes failed to polish: the starts
                    # it left, with their optima that were not tried.
                    screen_more(early=False)
                    polish_all(from_screen([i for i in _distinct_optima(screen, n_path)
                                         if i not in tried and not any(
                                             _same_optimum(screen[i], screen[j], n_path)
                                             for j in tried)][:POLISHED_ROUTES]))
        else:
            polish_all([(k, x0, None) for k, x0 in candidates])
    feasible = [a for a in attempts if _converged(a)]
    objectives = [a.objective for a in screen if _converged(a)] or [a.objective for a in feasible]
    starts = {"tried": max(len(screen), len(attempts)), "candidates": len(candidates),
              "converged": sum(map(_converged, screen)) if screen else len(feasible),
              "polished": len(attempts),
              "objective_min": min(objectives) if objectives else None,
              "objective_max": max(objectives) if objectives else None,
              "screen_time_s": sum(a.solve_time_s for a in screen),
              "warm_start": None if warm is None else _converged(warm),
              "turns_deg": [pv.turn_deg for pv in pivots]}
    held = any(map(_converged, screen))  # a path holds every margin at the screening's points
    if not feasible and not clock.out():
        # Every polish failed: phase 1 names what blocks, or finds a path to polish once more.
        verdict, start = diagnose(attempts + screen, "", starts)
        if verdict is not None:
            return verdict
        if start is not None:
            held = True
            routes.append(start)
            attempts.append(polish(*start))
            starts["polished"] += 1
            feasible = [a for a in attempts if _converged(a)]
    if not feasible:
        # the time limit can end the route search before any polish: the screening's solves
        tried = attempts or screen
        best = max(tried, key=lambda a: a.min_slack)
        M = clock.margins(model, pvecs[best.route], best.x[: st.shape.size], dense_w)
        viol = _violations(rows, req_dense, M, dense_w)
        dense = _dense_check(rows, req_dense, M, dense_w)
        msg = (f"no feasible path found from {len(tried)} start(s) (solver: {best.solver_status})"
               + (f"; most violated: {'; '.join(describe_violation(v) for v in viol[:3])}"
                  if viol else "")
               + ("; a path holding every margin at the coarse grid's points exists (the "
                  "screening or phase 1), the full transcription did not converge" if held else "")
)
        # A solver stopped by a limit (iterations, time) proves nothing: plan_failed; nor does
        # a polish that failed where a coarse path holds (IPOPT's Infeasible_Problem_Detected
        # is a local statement: seen in an exchange round of a 180 deg turn whose screening
        # and phase 1 had found such a path).
        limited = best.solver_status.startswith("Maximum_")
        status = "infeasible" if not limited and not held and (
            "Infeasible" in best.solver_status or viol) else "plan_failed"
        return make(False, status, msg, best, M, dense, viol, starts, st.collocation)

    best = min(feasible, key=lambda a: a.objective)
    origin = routes[attempts.index(best)][1]  # the guess `best` was solved from
    N = N_best = st.collocation  # N_best: the grid `best` was solved on

    def passes(a: Attempt) -> bool:
        return _holds(clock, model, pvecs[a.route], req_dense, a, dense_w)

    # Adaptive: an exchange that ended unsettled falls back to the uniform grid at the
    # configured N first (one more step), then doubles like the uniform transcription (seen on
    # §4.1 + Panda: the exchange's rounds never settle, uniform N = 50 from the same guess
    # succeeds in 2.4 s, docs/performance.md #15).
    fallback = int(cfg.transcription == "adaptive")
    for refinement in range(cfg.max_refinements + 1 + fallback):
        M = clock.margins(model, pvecs[best.route], best.x[: st.shape.size], dense_w)
        dense = _dense_check(rows, req_dense, M, dense_w)
        if dense.satisfied or refinement == cfg.max_refinements + fallback or clock.out():
            break
        # Dips between collocation points: double the grid and re-solve from the plan found.
        if refinement >= fallback:
            N *= 2
            st = _structure(problem, collocation=N, solver=solver)
        # Re-solve from the plan found, and when that does not pass the dense check also from
        # its original guess: a local optimum that dips between points may be kept by the warm
        # start (seen on a random scene). A try that passes comes first, then the objective.
        tries = [solve(uniform(), best.route, best.x[: st.shape.size])]
        if not passes(tries[0]):
            tries.append(solve(uniform(), best.route, origin))
        attempts += tries
        tries = [a for a in tries if _converged(a)]
        if not tries:
            break
        best, N_best = min(tries, key=lambda a: (not passes(a), a.objective)), N
    viol = _violations(rows, req_dense, M, dense_w)
    starts["refinement_solves"] = len(attempts) - starts["polished"]
    if dense.satisfied:
        return make(True, "success", "plan found and verified densely", best, M, dense, viol, starts, N_best)
    msg = f"plan fails the dense check: {describe_violation(viol[0])}" if viol else "dense check failed"
    return make(False, "plan_failed", msg, best, M, dense, viol, starts, N_best)


def plan_scenario(scenario: Scenario, initial: Pose | None = None, desired: Pose | None = None,
                  **kwargs) -> Plan:
    """Plan for a scenario given (estimated) poses of F° and F* in the world (default: true)."""
    problem = problem_from_scenario(scenario, initial or scenario.initial, desired or scenario.desired)
    return plan_path(problem, **kwargs)


def straight_line_margins(problem: Problem, samples: int = 2001) -> tuple[list[dict], np.ndarray]:
    """Violations of the straight-line path (all coefficients zero) and its dense margins."""
    st = _structure(problem)
    built = build(st)
    values = _param_values(problem, st)
    pvec = built.params.pack(values)
    w = np.linspace(0, 1, samples)
    M = evaluate_margins(built, pvec, np.zeros(st.shape.size), w)
    return _violations(built.rows, required_margins(built.rows, problem.config.margins), M, w), M


def _margin_structure(st: Structure) -> Structure:
    """Only the entities, obstacles and constraint options shape the margins of a pose (and,
    for a camera path, the parameter layout: the same vector serves both)."""
    return replace(st, shape=PathShape(1, 1), collocation=1, objective="none",
                   solver="ipopt", max_iter=0, max_cpu_time=0.0, elastic=False)


@lru_cache(maxsize=32)
def _pose_margin_graph(st: Structure) -> tuple:
    """(R (9,), t, p symbols, report margins with each visibility row 0, rows, params, the
    visibility rows' (row, clearance function, arguments)): the graph that
    ``_pose_margins_function`` and ``_pose_margins_vectorized`` share (built once)."""
    params = _Params(st)
    R, t, p = ca.SX.sym("R", 9), ca.SX.sym("t", 3), ca.SX.sym("p", params.size)
    sights: list = []
    _, rep, rows = _margins(st, ca.reshape(R, 3, 3), t, params.unpack(p), sights=sights)
    return R, t, p, rep, tuple(rows), params, tuple(sights)


@lru_cache(maxsize=32)
def _pose_margins_function(st: Structure) -> tuple[ca.Function, tuple, _Params]:
    """(vec R (9,), t, p) -> report margins, without building a solver (checks of executed
    paths, end poses, a camera path's dense checks)."""
    R, t, p, rep, rows, params, sights = _pose_margin_graph(st)
    rep = ca.SX(rep)
    for k, sight, args in sights:  # each visibility row's clearance, inlined
        rep[k] = sight(*args)
    return ca.Function("pose_margins", [R, t, p], [rep]), rows, params


@dataclass(frozen=True)
class _BatchedSights:
    """``_pose_margins_function`` by numpy with each visibility clearance function run once
    for all its (entity, obstacle) pairs, on their arguments side by side, instead of inlined
    per pair: a numpy call costs about the same for 250 or 750 numbers, and the clearances'
    golden sections are most of the instructions (§4.1: 3 x 2554 of 8108)."""

    main: Vectorized  # (R, t, p) -> margins (visibility rows 0), then per function its pairs' args
    sights: tuple  # per clearance function: (its Vectorized, report rows, argument sizes)

    def __call__(self, R, t, p) -> list[np.ndarray]:
        out = self.main(R, t, p)
        M, n = out[0], out[0].shape[1]
        for (vec, rows, sizes), A in zip(self.sights, out[1:]):
            k, m = len(rows), sum(sizes)  # A: (m, k) arguments column-major, per sample
            A = A.reshape(k, m, n).transpose(1, 0, 2).reshape(m, k * n)
            M[list(rows)] = vec(*np.split(A, np.cumsum(sizes)[:-1]))[0].reshape(k, n)
        return [M]


@lru_cache(maxsize=32)
def _pose_margins_vectorized(st: Structure) -> Vectorized | _BatchedSights | None:
    """The numpy evaluator of ``_pose_margins_function`` (built on first use: ~14 ms on §4.1,
    which validation's few end poses do not need)."""
    if not st.visibility:
        return vectorize(_pose_margins_function(st)[0])
    R, t, p, rep, _, _, sights = _pose_margin_graph(st)
    fns = list(dict.fromkeys(fn for _, fn, _ in sights))  # each clearance function once
    groups = [[(k, args) for k, f, args in sights if f is fn] for fn in fns]
    main = vectorize(ca.Function("pose_margins_main", [R, t, p], [rep] + [
        ca.horzcat(*(ca.vertcat(*args) for _, args in g)) for g in groups]))
    vecs = [vectorize(fn) for fn in fns]
    if main is None or None in vecs:
        return None
    return _BatchedSights(main, tuple(
        (v, tuple(k for k, _ in g), tuple(fn.nnz_in(i) for i in range(fn.n_in())))
        for v, fn, g in zip(vecs, fns, groups)))


def _pose_report(st: Structure, R: np.ndarray, t: np.ndarray, pvec: np.ndarray) -> np.ndarray:
    """Report margins (n_rows, n) of n poses: R (9, n) column-major rotations, t (3, n)."""
    n = t.shape[1]
    # With visibility rows the inlined function holds a golden section per (entity, obstacle)
    # pair: ~10 s and 1.3 GB to build at 100 entities x 50 boxes, so even validation's two
    # end poses take the batched evaluator, whose size grows with the pairs' arguments only.
    vec = _pose_margins_vectorized(st) if st.visibility or n >= VECTORIZE_FROM else None
    if vec is not None:
        return vec(R, t, pvec)[0]
    return _evaluated(_pose_margins_function(st)[0], None, (R, t, pvec), n)


def pose_margins(problem: Problem, poses) -> tuple[tuple, np.ndarray, np.ndarray]:
    """(rows, required (n_rows,), margins (n_rows, len(poses))) of camera poses in the
    problem's frame, e.g. an executed trajectory checked against the true scene."""
    st = _margin_structure(_structure(problem))
    rows, params = _pose_margin_graph(st)[4:6]
    # its rows: a margin_model of the structure just for them would build the margins twice
    pvec = params.pack(_param_values(problem, st, rows=rows))
    n = len(poses)
    t = np.array([p.t for p in poses], float).T.reshape(3, n)
    R = np.array([np.asarray(p.R, float).ravel(order="F") for p in poses]).T.reshape(9, n)
    return rows, required_margins(rows, problem.config.margins), _pose_report(st, R, t, pvec)
