"""Adaptive (exchange) transcription against the uniform one and an independent dense oracle.

On 30 generated scenes with rotations up to 180 deg (tests/transcription_cases.py: 3 entities,
no obstacle, 20 of them from 120 to 180 deg), planned once per transcription in this process
with iteration caps deciding every verdict (so the same on any machine): where both succeed
they reach the same local optimum (objective rel 1e-4), on at least MIN_BOTH scenes, MIN_DETOURS
of them scenes whose straight line the oracle rejects; every success passes an oracle on
10,001 samples of w built on tests/plan_oracle only. `python scripts/adaptive_vs_uniform.py`
prints the same comparison as a table with timings.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import transcription_cases as cases
from plan_oracle import cone_gap_deg, cone_gaps_deg, plan_shortfall
from vsplan import planner, transcription
from vsplan.generate import generate_scenario

# Measured (main at this test's landing; iteration caps, so on any machine): 28 of 30 both succeed,
# 18 of them detours (scenes 14 and 22: uniform plan_failed, adaptive succeeded).
MIN_BOTH = 24
MIN_DETOURS = 14


@pytest.fixture(scope="module")
def runs():
    """Every scene's pair of plans (one process, so the per-structure caches are shared)."""
    return [cases.compare(k) for k in range(cases.N_SCENES)]


def _table(runs, which) -> str:
    return "\n".join([cases.HEADER] + [cases.describe(r) for r in runs]) + "\n" + "\n".join(
        f"scene {r['scene']} (seed {r['seed']}): {p}" for r in runs for p in cases.problems(r)[which])


def test_adaptive_and_uniform_reach_the_same_optimum_where_both_succeed(runs, record_error):
    assert len(runs) >= 30 and max(r["turn_deg"] for r in runs) > 179.9
    both = [r for r in runs if r["rel"] is not None]
    detours = [r for r in both if r["detour"]]
    for which in ("optimum", "limit"):
        assert not any(cases.problems(r)[which] for r in runs), _table(runs, which)
    assert len(both) >= MIN_BOTH and len(detours) >= MIN_DETOURS, \
        (len(both), len(detours), _table(runs, "optimum"))
    record_error(f"adaptive vs uniform objective (rel), {len(both)} scenes both succeed, "
                 f"{len(detours)} detours", max(r["rel"] for r in both))


def test_every_success_passes_the_dense_oracle(runs, record_error):
    assert not any(cases.problems(r)["oracle"] for r in runs), _table(runs, "oracle")
    checked = [r[f"{m}_oracle"] for r in runs for m in cases.MODES if r[m].success]
    assert sum(r["adaptive"].success for r in runs) >= MIN_BOTH
    for r in runs:
        a = r["adaptive"]
        if a.success:
            tr = a.transcription
            assert tr["mode"] == "adaptive" and tr["rounds"] >= 1 and tr["pairs"] > 0
    record_error(f"{len(checked)} plans vs {cases.SAMPLES}-sample oracle (worst requirement - "
                 "margin)", max(-min(c.values()) for c in checked))


def test_vectorised_cone_gaps_are_the_plain_formula():
    """plan_oracle.cone_gaps_deg (used by the oracle above) is plan_oracle.cone_gap_deg."""
    rng = np.random.default_rng(0)
    C = rng.normal(size=(3, 4, 3)) + [0, 0, 10]
    r = np.array([1.0, 0.5, 0.0, 2.0])
    i, j = np.triu_indices(4, 1)
    want = [[cone_gap_deg(c[a], r[a], c[b], r[b]) for a, b in zip(i, j)] for c in C]
    assert np.allclose(cone_gaps_deg(C, r), want, rtol=0, atol=1e-12)


def test_local_minima_are_found_row_by_row():
    """transcription.local_minima: interior strict minima below the threshold, per row."""
    w = np.linspace(0, 1, 101)
    slack = np.vstack([np.cos(6 * np.pi * w), w * 0 + 1.0, (w - 0.3) ** 2 - 0.01])
    got = transcription.local_minima(slack, np.array([0.0, 0.0, 0.0]))
    assert sorted(got) == [(0, 17), (0, 50), (0, 83), (2, 30)]
    sel = transcription.add_pairs(transcription.cover(3, 2), [(2, 0.3), (0, 0.5)])
    assert sel.w == (1 / 3, 0.3, 0.5, 2 / 3) or np.allclose(sel.w, (0.3, 1 / 3, 0.5, 2 / 3))
    assert sel.pairs == 3 + 3 + 2


def test_new_pairs_add_a_violated_minimum_with_its_half_way_points():
    """transcription.new_pairs on closed-form slack: a violated row gains its minima and, at
    its lowest one, the points half-way to its nearest held w on either side (the right one
    snapped to a point already in the selection within a quarter of the distance); a row below
    its threshold but not violated gains its minimum only; held pairs are not repeated."""
    w = np.linspace(0, 1, 1001)
    base = transcription.Selection((0.25, 0.5, 0.75), ((0, 1), (0, 1), (0, 1)))
    sel = transcription.add_pairs(base, [(1, 0.47)])  # a point that row 0 is not held at
    # row 0 dips at 0.42 (-0.01, its lowest) and at 0.9 (-0.005, no half-way points there)
    slack = np.vstack([np.minimum((w - 0.42) ** 2 - 0.01, (w - 0.9) ** 2 - 0.005),
                       (w - 0.8) ** 2 + 0.0005])
    got = transcription.new_pairs(sel, slack, np.array([0.001, 0.001]), w,
                                  violation=np.array([0.001, 0.001]))
    assert np.allclose([v for _, v in got], [0.335, 0.42, 0.47, 0.9, 0.8], atol=1e-12)
    assert [r for r, _ in got] == [0, 0, 0, 0, 1]
    assert 0.47 in [v for _, v in got]  # the existing point itself, not a new sample near it
    plain = transcription.new_pairs(sel, slack, np.array([0.001, 0.001]), w)
    assert np.allclose([v for _, v in plain], [0.42, 0.9, 0.8], atol=1e-12)
    again = transcription.add_pairs(sel, got)
    assert transcription.new_pairs(again, slack, np.array([0.001, 0.001]), w,
                                   violation=np.array([0.001, 0.001])) == []


def test_a_warm_round_stopped_at_its_cap_continues_warm(monkeypatch):
    """§4.2 with the warm cap below what its last round needs (11 iterations): the round goes
    on from its own iterate instead of a cold re-solve (which may leave the route), and reaches
    the uniform grid's optimum (rel 1e-4)."""
    from dataclasses import replace
    from pathlib import Path

    from vsplan import planner
    from vsplan.scenario import load_scenario

    sc = load_scenario(Path(__file__).parents[1] / "scenarios" / "paper_three_spheres.yaml")
    uniform = planner.plan_scenario(replace(sc, planner=replace(sc.planner, transcription="uniform")),
                                    n_starts=1)
    monkeypatch.setattr(planner, "WARM_MAX_ITER", 8)
    monkeypatch.setattr(planner, "SQP_ROUNDS", False)  # IPOPT's warm rounds are pinned
    cold, solve_once = [], planner._solve_once

    def spy(built, pvec, values, x0, s0=None, duals=(), *args, **kwargs):
        cold.append(not duals)
        return solve_once(built, pvec, values, x0, s0, duals, *args, **kwargs)

    monkeypatch.setattr(planner, "_solve_once", spy)
    plan = planner.plan_scenario(sc, n_starts=1)
    assert plan.status == "success" and uniform.status == "success"
    assert plan.transcription["mode"] == "adaptive"
    assert max(r["iterations"] for r in plan.transcription["round_log"]) > 8  # the cap was hit
    assert cold[0] and not any(cold[1:]), cold  # round 0 only is cold
    assert abs(plan.objective - uniform.objective) <= 1e-4 * abs(uniform.objective)


@pytest.mark.parametrize("name", ["paper_three_spheres", "two_spheres_three_points"])
def test_sqp_rounds_reach_the_ipopt_rounds_optimum(name, record_error, monkeypatch):
    """Exchange rounds solved by sqpmethod (planner.SQP_ROUNDS) end at the optimum that IPOPT's
    rounds reach (objective rel 1e-6, the same pairs held), with fewer
    iterations, and the plan passes the 10,001-sample oracle of tests/plan_oracle."""
    from pathlib import Path

    from vsplan.scenario import load_scenario

    sc = load_scenario(Path(__file__).parents[1] / "scenarios" / f"{name}.yaml")
    plugins, solve_once = [], planner._solve_once

    def spy(built, *args, **kwargs):
        out = solve_once(built, *args, **kwargs)
        plugins.append((built.plugin, planner._converged(out)))
        return out

    monkeypatch.setattr(planner, "_solve_once", spy)
    sqp = planner.plan_scenario(sc, n_starts=1)
    assert ("sqpmethod", True) in plugins and all(ok for p, ok in plugins if p == "sqpmethod")
    monkeypatch.setattr(planner, "SQP_ROUNDS", False)
    plugins.clear()
    ipopt = planner.plan_scenario(sc, n_starts=1)
    assert all(p == "ipopt" for p, _ in plugins)
    assert sqp.success and ipopt.success
    assert sqp.transcription["pairs"] == ipopt.transcription["pairs"]
    rel = abs(sqp.objective - ipopt.objective) / abs(ipopt.objective)
    assert rel <= 1e-6, (sqp.objective, ipopt.objective)
    assert sum(r["iterations"] for r in sqp.transcription["round_log"]) < \
        sum(r["iterations"] for r in ipopt.transcription["round_log"])
    got = plan_shortfall(sc, sqp, planner.END_RAMP, cases.SAMPLES)
    assert not cases.violated(got), got
    record_error(f"{name}: SQP rounds vs IPOPT's, objective (rel)", rel)


def test_a_scene_whose_round_fails_cold_plans(record_error, monkeypatch):
    """A generated 4-sphere + point + box scene turning 134 deg (scripts/route_search.py's
    last): its round 2 is feasible, but the cold re-solve after the warm ones ends in IPOPT's
    Infeasible_Problem_Detected (session 7: plan_failed after 15 s, 'fov point[0] top'); the
    round's elastic solve (planner._elastic_round) reaches e = 0 and the exchange goes on.
    Iteration caps decide (the time limit is far away); the plan must pass the 10,001-sample
    oracle of tests/plan_oracle."""
    sc = generate_scenario(4, 1, 1, 2, rotation_deg=(100, 150))
    sc = replace(sc, planner=replace(sc.planner, max_cpu_time=600.0))
    elastic = planner._elastic_round
    calls = []
    monkeypatch.setattr(planner, "_elastic_round", lambda *a, **k: calls.append(1) or elastic(*a, **k))
    plan = planner.plan_scenario(sc)
    assert plan.success, plan.message
    assert calls, "no round needed the elastic solve: this test no longer pins it"
    got = plan_shortfall(sc, plan, planner.END_RAMP, cases.SAMPLES)
    assert not cases.violated(got), got
    record_error("(4,1,1) seed 2 plan vs 10,001-sample oracle (worst requirement - margin)",
                 -min(got.values()))
