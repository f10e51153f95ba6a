"""Which margin rows the NLP holds at which path parameters w (docs/design.md §7).

The margins are semi-infinite constraints (every w in [0, 1]); the NLP holds finitely many.

* ``uniform``: every row at N evenly spaced interior points; when the dense check fails, N is
  doubled (``planner.plan_path``).
* ``adaptive`` (an exchange method): round 0 holds every row at a coarse cover of ``COVER``
  points; after each solve every margin is evaluated on the dense grid (mapped calls, coarse
  to fine, the whole grid before the loop ends), and the local minima of each row that fall
  below its requirement plus a band become new (w, row) inequalities, row by row, so a slack
  pair of entities costs nothing; at its lowest violated minimum a row also gains the points
  half-way to its nearest held pairs (``new_pairs``); the NLP is re-solved from the previous
  solution until the dense check holds.

A ``Selection`` is the set of (w, row) pairs, grouped by w into points; the planner builds the
NLP of a selection and solves it. This module holds no solver: ``exchange`` takes the build,
solve and margin functions as arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COVER = 6  # round 0: every row at this many evenly spaced interior points
# The loop works against the NLP's own (inflated) requirement, so that it converges to the
# same semi-infinite problem as the uniform grid as N grows: a dense local minimum below
# inflated + BAND * (inflated - required) is added, and the loop stops when no row is below
# inflated - TOLERANCE * (inflated - required) anywhere on the dense grid.
BAND = 0.25
TOLERANCE = 0.02
MAX_ROUNDS = 12
# Between rounds the dense grid is searched coarse to fine (every STRIDE-th sample, then the
# neighbourhoods of the coarse minima); the whole grid is evaluated before the loop stops.
STRIDE = 8


@dataclass(frozen=True)
class Selection:
    """Points w (n,) in (0, 1) and, per point, the report rows held there (sorted indices)."""

    w: tuple
    rows: tuple  # tuple of tuples of row indices, aligned with w

    @property
    def pairs(self) -> int:
        """Number of (w, row) pairs."""
        return sum(len(r) for r in self.rows)


def cover(n_rows: int, n_points: int = COVER) -> Selection:
    """Every row at n_points evenly spaced interior points."""
    w = tuple(float(v) for v in np.arange(1, n_points + 1) / (n_points + 1))
    return Selection(w, tuple(tuple(range(n_rows)) for _ in w))


def local_minima(slack: np.ndarray, threshold: np.ndarray) -> list[tuple[int, int]]:
    """(row, sample) of every interior local minimum of each row of slack (n_rows, n_w) that
    lies below its threshold (n_rows,); a flat minimum counts once (its first sample)."""
    s = slack[:, 1:-1]
    left, right = slack[:, :-2], slack[:, 2:]
    is_min = (s < left) & (s <= right) & (s < threshold[:, None])
    i, j = np.nonzero(is_min)
    return list(zip(i.tolist(), (j + 1).tolist()))


def add_pairs(sel: Selection, pairs: list[tuple[int, float]]) -> Selection:
    """The selection with (row, w) pairs added (a w already present gains the row)."""
    by_w = {w: set(r) for w, r in zip(sel.w, sel.rows)}
    for row, w in pairs:
        by_w.setdefault(float(w), set()).add(int(row))
    ws = sorted(by_w)
    return Selection(tuple(ws), tuple(tuple(sorted(by_w[w])) for w in ws))


def new_pairs(sel: Selection, slack: np.ndarray, threshold: np.ndarray, dense_w: np.ndarray,
              violation: np.ndarray | None = None, grid: np.ndarray | None = None
              ) -> list[tuple[int, float]]:
    """(row, w) pairs the selection does not hold yet: every local minimum of slack (n_rows,
    k) at samples dense_w (k,) below its row's threshold and, where a row's lowest such minimum
    is below -violation (n_rows,), the two points half-way from it to the row's nearest held w
    (or end) on either side, snapped to a point of the selection or of this round within a
    quarter of that distance, else to the nearest sample of grid (the whole dense grid;
    default dense_w).

    Why the half-way points: between two held points a row sags, and held at its lowest sample
    only it sags again, about half-way between there and the neighbour (§4.1: the same two rows
    re-added for 10 rounds, 2 pairs a round); holding those points too localises the row's
    binding w about four times faster per round. Only at the row's lowest minimum: a row that
    violates at several places is a path still moving between rounds, where more points cost
    without settling (a generated 4-sphere + box scene, 120-180 deg: 12 unsettled rounds with
    neighbours at every violated minimum, 7 settled rounds with them at the lowest only).
    Snapping to existing points costs a pair, not a point (every point evaluates all rows'
    derivatives)."""
    grid = dense_w if grid is None else grid
    held = {(r, w) for w, rows in zip(sel.w, sel.rows) for r in rows}
    by_row: dict = {}
    for w, rows in zip(sel.w, sel.rows):
        for r in rows:
            by_row.setdefault(r, []).append(w)
    minima = [(i, j, float(dense_w[j])) for i, j in local_minima(slack, threshold)
              if (i, float(dense_w[j])) not in held]  # a held one: the solver's tolerance
    out = {(i, w) for i, _, w in minima}
    points = set(sel.w) | {w for _, w in out}  # snap targets, growing
    worst: dict = {}  # row -> sample of its lowest new minimum
    for i, j, _ in minima:
        if i not in worst or slack[i, j] < slack[i, worst[i]]:
            worst[i] = j
    for i, j, w in minima:
        if violation is None or worst[i] != j or not slack[i, j] < -violation[i]:
            continue
        hw = np.asarray(by_row.get(i, []), float)
        for side in (hw[hw < w].max(initial=0.0), hw[hw > w].min(initial=1.0)):
            target, reach = 0.5 * (w + side), 0.25 * abs(side - w)
            near = [p for p in points if abs(p - target) <= reach]
            v = (min(near, key=lambda p: (abs(p - target), p)) if near
                 else float(grid[np.argmin(np.abs(grid - target))]))
            if min(w, side) < v < max(w, side):
                out.add((i, v))
                points.add(v)
    return sorted(p for p in out if p not in held)


def coarse_to_fine(evaluate, n_w: int, threshold: np.ndarray, stride: int = STRIDE):
    """(slack (n_rows, k), sample indices (k,)) on every stride-th dense sample plus every
    sample next to a coarse local minimum below threshold (n_rows,): each such minimum's dense
    neighbourhood is evaluated in full. evaluate(indices) -> slack (n_rows, len(indices))."""
    coarse = np.array(sorted({*range(0, n_w, stride), n_w - 1}))  # not np.unique: see planner
    S = evaluate(coarse)
    near = set()
    for _, j in local_minima(S, threshold):
        near.update(range(coarse[j - 1] + 1, coarse[j + 1]))
    near = np.array(sorted(near.difference(coarse.tolist())), int)
    if not len(near):
        return S, coarse
    idx = np.concatenate([coarse, near])
    order = np.argsort(idx)
    return np.hstack([S, evaluate(near)])[:, order], idx[order]


@dataclass(frozen=True)
class Round:
    """One exchange round: the pairs held, what the solve and the dense check gave."""

    pairs: int
    points: int
    solver_status: str
    objective: float
    iterations: int
    solve_time_s: float
    build_time_s: float
    dense_worst: float  # worst dense slack after the solve (>= 0 satisfied)
    added: int  # pairs added for the next round

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def exchange(start: Selection, solve, check, gap: np.ndarray, dense_w: np.ndarray,
             max_rounds: int = MAX_ROUNDS, out_of_time=lambda: False):
    """Exchange loop. solve(selection, previous) -> (attempt, converged, build_s);
    check(attempt, indices) -> slack (n_rows, len(indices)) at those dense samples against the
    NLP's requirement; gap (n_rows,): inflated minus required margin. Returns (attempt,
    selection, rounds) of the last solve; it ends when every row is within TOLERANCE * gap of
    its requirement on the whole dense grid, a solve fails, no new pair is found, after
    max_rounds, or when out_of_time()."""
    sel, previous, rounds = start, None, []
    tol = TOLERANCE * gap + 1e-9
    everything = np.arange(len(dense_w))
    while True:
        attempt, ok, build_s = solve(sel, previous)
        add, worst = [], float("nan")
        if ok:
            for search in ("coarse", "full"):
                if search == "coarse":
                    slack, idx = coarse_to_fine(lambda i: check(attempt, i), len(dense_w), BAND * gap)
                else:
                    slack, idx = check(attempt, everything), everything
                worst = float(slack.min())
                if np.any(slack.min(axis=1) < -tol):
                    add = new_pairs(sel, slack, BAND * gap, dense_w[idx], tol, dense_w)
                if add:
                    break
        rounds.append(Round(sel.pairs, len(sel.w), attempt.solver_status, attempt.objective,
                            attempt.iterations, attempt.solve_time_s, build_s, worst, len(add)))
        if not ok or not add or len(rounds) >= max_rounds or out_of_time():
            return attempt, sel, rounds
        sel, previous = add_pairs(sel, add), (attempt, sel)
