"""Documented limits (vsplan.limits), YAML and CLI edge cases of issue 20, one assertion each.

The work estimates are held against what they estimate: the planner's own row counts of the
shipped scenes must never exceed planner_rows (an upper bound). Messages name the key to change.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from vsplan import limits as L
from vsplan import planner
from vsplan.scenario import ScenarioError, load_scenario, scenario_from_dict
from vsplan.spec import FieldError, load_yaml, show

ROOT = Path(__file__).resolve().parents[1]
THREE = yaml.safe_load((ROOT / "scenarios" / "paper_three_spheres.yaml").read_text())


def _error(**edits) -> ScenarioError:
    data = copy.deepcopy(THREE)
    for dotted, value in edits.items():
        node, keys = data, dotted.split("__")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    return info.value


@pytest.mark.parametrize("scene", sorted(p.stem for p in (ROOT / "scenarios").glob("*.yaml")))
def test_row_estimate_bounds_the_planner(scene):
    s = load_scenario(ROOT / "scenarios" / f"{scene}.yaml")
    boxes = sum(ob.kind == "box" for ob in s.obstacles)
    nlp, report, planes = L.planner_rows(len(s.target.spheres), len(s.target.points), boxes,
                                         len(s.obstacles) - boxes, s.planner.visibility)
    built = planner.build(planner._structure(planner.problem_from_scenario(s, s.initial, s.desired)))
    st = built.structure
    assert built.n_g // st.collocation <= nlp
    assert len(built.rows) <= report
    assert planner.n_separators(st) == planes


def test_work_limits_name_the_key():
    e = _error(control__dt=1e-7)
    assert e.path == "control.dt" and "3e+08 steps" in e.problem and "limit 1e+06" in e.problem
    e = _error(control__lambda1=200.0)  # x dt 0.02 = 4
    assert e.path == "control.lambda1" and ">= 2" in e.problem
    e = _error(planner__collocation=600)  # x 2^3 refinements
    assert e.path == "planner.collocation" and "4800 points" in e.problem
    e = _error(planner__dense_samples=150)  # 4 (50 + 1) + 1 = 205
    assert e.path == "planner.dense_samples" and "needs >= 205" in e.problem
    e = _error(camera__K=[[0.5, 0, 400], [0, 0.5, 300], [0, 0, 1]])
    assert e.path == "camera.K" and ">= 1 px" in e.problem


def test_counts_are_checked_before_the_pairs():
    spheres = [{"center": [0.0, 0.0, 30.0], "radius": 1.0}] * (L.MAX_ENTITIES + 1)
    e = _error(target__spheres=spheres)  # every pair coincides: the count must come first
    assert e.path == "target.spheres" and f"at most {L.MAX_ENTITIES}" in e.problem


def test_far_entity_does_not_merge_near_ones():
    # One entity at the coordinate limit made the tolerance of every pair 1e-9 x 1e9 = 1.
    e = _error(target__spheres=[{"center": [-10, 2, 20], "radius": 0.1},
                                {"center": [-10, 2.5, 20], "radius": 0.1},
                                {"center": [5, 5, 1e9], "radius": 2}])
    assert "same centre" not in e.problem


def test_yaml_edge_cases():
    d = load_yaml("a: &s {x: 1, y: 2}\nb: {<<: *s, y: 3}\n")
    assert d["b"] == {"x": 1, "y": 3} and not d["b"].dupes
    assert load_yaml("c: {x: 1, x: 2}\n")["c"].dupes == [("x", 1, 1)]
    with pytest.raises(FieldError, match="nesting deeper than 64"):
        load_yaml("a: " + "[" * 200 + "]" * 200)
    with pytest.raises(FieldError, match="nesting deeper than 64"):
        load_yaml("".join(" " * i + "k:\n" for i in range(100)))
    with pytest.raises(FieldError, match="more than 4300 digits"):
        load_yaml("a: 1" + "0" * 5000)
    assert show(10**400) == "1e+400" and show(-(10**20)) == "-1e+20"


def test_overflow_and_long_values_are_shown_short():
    e = _error(planner__collocation=10**400)
    assert "1e+400" in e.problem and ".inf" not in e.problem
    e = _error(planner__solver="x" * 200_000)
    assert len(str(e)) < 200
    e = _error(name="two\nlines")
    assert e.path == "name" and "\n" not in str(e)


def test_degree_one_is_the_straight_line():
    # Documented as the straight line; it failed to build ("incr>=1"). With no free
    # coefficient the plan is the straight line, and its verdict is the straight line's.
    data = copy.deepcopy(THREE)
    data["planner"]["degree"] = {"rotation": 1, "translation": 1}
    s = scenario_from_dict(data)
    plan = planner.plan_scenario(s)
    problem = planner.problem_from_scenario(s, s.initial, s.desired)
    violations, _ = planner.straight_line_margins(problem)
    assert plan.status == "infeasible" and violations  # two spheres overlap on the line
    assert {v["constraint"] for v in plan.violations} <= {v["constraint"] for v in violations}


# --- CLI arguments and streams ----------------------------------------------------------------

@pytest.mark.parametrize("argv, needle", [
    (["estimate", "SCENE", "--seed", "-1"], "--seed"),
    (["estimate", "SCENE", "--accept-px", "nan"], "--accept-px"),
    (["estimate", "SCENE", "--accept-px", "-1"], "--accept-px"),
    (["solve", "SCENE", "--time-limit", "0"], "--time-limit"),
    (["schema", "-o", "NODIR/x.json"], "cannot write"),
    (["init", ""], "must not be empty"),
    (["validate", "/dev/zero"], "larger than"),
])
def test_bad_arguments_exit_2(argv, needle, tmp_path, capsys):
    from vsplan.cli import main

    argv = [a.replace("SCENE", str(ROOT / "scenarios" / "paper_three_spheres.yaml"))
             .replace("NODIR", str(tmp_path / "missing")) for a in argv]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and needle in err and "internal error" not in err, err


def test_stdin_is_read_once_and_a_full_stdout_is_one_line():
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    text = (ROOT / "scenarios" / "paper_three_spheres.yaml").read_bytes()
    proc = subprocess.run([sys.executable, "-m", "vsplan", "validate", "/dev/stdin"], input=text,
                          capture_output=True, env=env, timeout=120)
    assert proc.returncode == 0 and proc.stdout.startswith(b"OK paper-three-spheres")
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "vsplan", "validate",
                               str(ROOT / "scenarios")], stdout=full, stderr=subprocess.PIPE,
                              env=env, timeout=120, text=True)
    assert proc.returncode == 1 and proc.stderr.splitlines() == [
        "vsplan validate: cannot write the output: No space left on device"]
