"""The command line: validate / schema / init, --help everywhere, and a corpus of bad files.

Each malformed file (written here, into tmp_path) must give exit code 2 and one line on stderr
naming the offending field, never a traceback; the API must raise ScenarioError with that
path, and for structural faults the JSON Schema (checked by jsonschema, independently of
vsplan's validator) must reject the file too.
"""

from __future__ import annotations

import copy
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml

from vsplan.cli import build_parser, main
from vsplan.scenario import ScenarioError, json_schema, load_scenario


ROOT = Path(__file__).resolve().parents[1]
BASE_FILE = ROOT / "scenarios" / "paper_sphere_points_obstacle.yaml"
BASE = yaml.safe_load(BASE_FILE.read_text())


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# --- the corpus --------------------------------------------------------------------------------
# (id, edit of a copy of BASE or raw file text, field path, problem regex, rejected by the schema)

def _set(*keys_value):
    *keys, value = keys_value

    def edit(d):
        node = d
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value

    return edit


def _strict(edit):
    """edit, with planner.end_margins: strict (end poses inside a required margin refused)."""
    def both(d):
        edit(d)
        d.setdefault("planner", {})["end_margins"] = "strict"
    return both


CORPUS = [
    ("unknown-top-key", lambda d: d.update(obstacle=d.pop("obstacles")), "obstacle",
     r"unknown key \(did you mean 'obstacles'\?\)", True),
    ("typo-radius", lambda d: d["target"]["spheres"][0].update(radus=d["target"]["spheres"][0].pop("radius")),
     "target.spheres[0].radus", r"did you mean 'radius'", True),
    ("case-K", lambda d: d["camera"].update(k=d["camera"].pop("K")), "camera.k", r"did you mean 'K'", True),
    ("missing-K", lambda d: d["camera"].pop("K"), "camera.K", r"required key is missing", True),
    ("missing-desired", lambda d: d["poses"].pop("desired"), "poses.desired", r"required", True),
    ("missing-t", lambda d: d["poses"]["initial"].pop("t"), "poses.initial.t", r"required", True),
    ("negative-radius", _set("target", "spheres", 0, "radius", -2), "target.spheres[0].radius",
     r"^must be > 0, got -2$", True),
    ("string-radius", _set("target", "spheres", 0, "radius", "two"), "target.spheres[0].radius",
     r"must be a number, got 'two' \(a string\)", True),
    ("bool-radius", _set("target", "spheres", 0, "radius", True), "target.spheres[0].radius",
     r"must be a number, got true", True),
    ("short-center", _set("target", "spheres", 0, "center", [0, 0]), "target.spheres[0].center",
     r"must be a list of 3 numbers, got 2 items", True),
    ("nan-center", _set("target", "spheres", 0, "center", [0, float("nan"), 20]),
     "target.spheres[0].center[1]", r"must be finite, got \.nan", False),
    ("inf-K", lambda d: d["camera"]["K"][0].__setitem__(0, float("inf")), "camera.K[0][0]",
     r"must be finite", False),
    ("K-two-rows", lambda d: d["camera"]["K"].pop(), "camera.K", r"3x3 matrix .* got 2 rows", True),
    ("K-lower", lambda d: d["camera"]["K"][1].__setitem__(0, 5), "camera.K", r"upper-triangular", False),
    ("K-focal", lambda d: d["camera"]["K_estimated"][1].__setitem__(1, -496), "camera.K_estimated",
     r"focal lengths must be > 0", False),
    ("K22", lambda d: d["camera"]["K"][2].__setitem__(2, 2), "camera.K", r"K\[2\]\[2\] = 1", False),
    ("image-size-1", _set("camera", "image_size", [800]), "camera.image_size",
     r"list of 2 integers, got 1 items", True),
    ("image-size-float", _set("camera", "image_size", [800.5, 600]), "camera.image_size[0]",
     r"must be an integer, got 800\.5", True),
    ("image-size-zero", _set("camera", "image_size", [0, 600]), "camera.image_size[0]", r"must be > 0", True),
    ("image-too-small", _set("camera", "image_size", [200, 150]), r"target.spheres[0]",
     r"px outside the (left|right|top|bottom) border of the image at the initial pose with camera\.K$", False),
    ("not-a-rotation", _set("poses", "initial", {"R": [[2, 0, 0], [0, 2, 0], [0, 0, 2]], "t": [-35, 10, 10]}),
     "poses.initial.R", r"expected a rotation matrix", False),
    ("reflection", _set("poses", "desired", {"R": [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "t": [0, 0, 0]}),
     "poses.desired.R", r"det = -1", False),
    ("rotvec-and-R", lambda d: d["poses"]["initial"].update(R=np.eye(3).tolist()), "poses.initial",
     r"give exactly one of 'rotvec' or 'R', not both", True),
    ("no-rotation", lambda d: d["poses"]["desired"].pop("rotvec"), "poses.desired",
     r"give exactly one of 'rotvec' or 'R'$", True),
    ("rotvec-4", _set("poses", "initial", "rotvec", [0, 0, 0, 1]), "poses.initial.rotvec",
     r"list of 3 numbers, got 4 items", True),
    ("t-string", _set("poses", "initial", "t", "here"), "poses.initial.t", r"must be a list of 3 numbers", True),
    ("duplicate-sphere", lambda d: d["target"]["spheres"].append(dict(d["target"]["spheres"][0])),
     "target.spheres[1]", r"same centre as target.spheres\[0\]", False),
    ("intersecting-spheres", lambda d: d["target"]["spheres"].append({"center": [0, 0, 24], "radius": 2}),
     "target.spheres[1]", r"intersects target.spheres\[0\] \(centre distance 4 < sum of radii 5\)", False),
    ("point-in-sphere", lambda d: d["target"]["points"].append([0, 1, 20]), "target.points[2]",
     r"on or inside target.spheres\[0\]", False),
    ("duplicate-point", lambda d: d["target"]["points"].append([6, 4, 20]), "target.points[2]",
     r"same centre as target.points\[0\]", False),
    ("rank", _set("target", "points", [[6, 4, 20]]), "target",
     r"cannot constrain 6 degrees of freedom", False),
    ("empty-target", _set("target", {"spheres": [], "points": []}), "target", r"at least one", False),
    ("spheres-mapping", _set("target", "spheres", {"center": [0, 0, 20], "radius": 3}), "target.spheres",
     r"must be a list, got", True),
    ("point-behind", lambda d: d["target"]["points"].append([-60, 15, 5]), "target.points[2]",
     r"behind the camera at the initial pose \(depth of its nearest point z - r = -20\.54\)", False),
    ("point-outside", lambda d: d["target"]["points"].append([60, 0, 20]), "target.points[2]",
     r"px outside the \w+ border of the image at the (initial|desired) pose", False),
    ("camera-in-obstacle", lambda d: d["obstacles"].append({"sphere": {"center": [0, 0, 0], "radius": 1}}),
     "poses.desired.t", r"camera centre is inside obstacles\[1\] \(sphere\), 1 from its surface", False),
    ("clearance-obstacle", _strict(lambda d: d["obstacles"].append({"sphere": {"center": [0, 0, -2.5], "radius": 1}})),
     "poses.desired.t", r"camera centre is 1\.5 from obstacles\[1\] \(sphere\), less than "
     r"planner\.margins\.clearance = 2", False),
    ("clearance-target", _strict(_set("poses", "desired", "t", [0, 0, 16])), "poses.desired.t",
     r"camera centre is 1 from the surface of target.spheres\[0\]", False),
    ("target-in-obstacle", _set("obstacles", 0, "box", {"center": [0, 0, 23.5], "size": [2, 2, 2]}),
     "target.spheres[0]", r"intersects obstacles\[0\] \(box\) \(its centre is 2\.5 from the obstacle, less than its radius 3\)", False),
    ("point-in-obstacle", lambda d: d["target"]["points"].append([-16, 4, 2]), "target.points[2]",
     r"lies inside obstacles\[0\] \(box\), 5 from its surface", False),
    ("hidden-by-obstacle", lambda d: d["obstacles"].append({"sphere": {"center": [0, 0, 10], "radius": 1}}),
     "target.spheres[0]", r"hidden by obstacles\[1\] \(sphere\) at the desired pose", False),
    ("occluded-point", lambda d: d["target"]["points"].append([0, 0, 30]), "target.points[2]",
     r"overlaps target.spheres\[0\] in the image", False),
    ("end-margins", _set("planner", "end_margins", "strct"), "planner.end_margins",
     r"did you mean 'strict'", True),
    ("objective", _set("planner", "objective", "shortest"), "planner.objective",
     r"must be one of 'length', 'none', got 'shortest'", True),
    ("solver-typo", _set("planner", "solver", "ipot"), "planner.solver", r"did you mean 'ipopt'", True),
    ("point-occlusion", _set("planner", "point_occlusion", "exact"), "planner.point_occlusion",
     r"must be one of", True),
    ("collocation-0", _set("planner", "collocation", 0), "planner.collocation", r"must be >= 1, got 0", True),
    ("collocation-float", _set("planner", "collocation", 2.5), "planner.collocation", r"integer", True),
    ("degree-int", _set("planner", "degree", 4), "planner.degree", r"must be a mapping, got 4", True),
    ("degree-0", _set("planner", "degree", {"rotation": 0, "translation": 4}), "planner.degree.rotation",
     r"must be >= 1", True),
    ("margin-negative", _set("planner", "margins", "image_px", -1), "planner.margins.image_px",
     r"must be >= 0, got -1", True),
    ("margin-typo", lambda d: d["planner"]["margins"].update(clearence=d["planner"]["margins"].pop("clearance")),
     "planner.margins.clearence", r"did you mean 'clearance'", True),
    ("visibility-string", _set("planner", "visibility", "yes please"), "planner.visibility",
     r"must be true or false", True),
    ("obstacle-kind", _set("obstacles", 0, {"cube": {"center": [0, 0, 0]}}), "obstacles[0].cube",
     r"unknown kind; expected 'box' or 'sphere'", True),
    ("obstacle-two-kinds", lambda d: d["obstacles"][0].update(sphere={"center": [50, 0, 0], "radius": 1}),
     "obstacles[0]", r"must have exactly one key", True),
    ("box-size", _set("obstacles", 0, "box", "size", [10, -12, 14]), "obstacles[0].box.size[1]",
     r"must be > 0, got -12", True),
    ("box-rotation", lambda d: d["obstacles"][0]["box"].update(R=[[1, 0, 0], [0, 1, 0], [0, 0.5, 1]]),
     "obstacles[0].box.R", r"expected a rotation matrix", False),
    ("ball-radius", lambda d: d["obstacles"].append({"sphere": {"center": [50, 0, 0], "radius": 0}}),
     "obstacles[1].sphere.radius", r"must be > 0, got 0", True),
    # images of more than 2^23 pixels: detection held 2.4 GB for 12000 x 12000 (MemoryError)
    ("image-size-images", lambda d: (d["camera"].update(image_size=[4097, 2048]),
                                     d.update(images={"initial": "a.png", "desired": "b.png"})),
     "camera.image_size", r"4097x2048 = 8390656 pixels is more than 8388608 for images", False),
    ("image-size-rendered", lambda d: (d["camera"].update(image_size=[4097, 2048]),
                                       d.setdefault("estimation", {})
                                       .update(measurement="rendered")),
     "camera.image_size", r"more than 8388608 for estimation.measurement: rendered", False),
    # below MIN_LENGTH a sphere's image moments underflow: `vsplan estimate` was an internal error
    ("radius-1e-300", _set("target", "spheres", 0, "radius", 1e-300), "target.spheres[0].radius",
     r"must be >= 1e-09, got 1e-300", True),
    ("box-size-tiny", _set("obstacles", 0, "box", "size", [10, 1e-12, 14]),
     "obstacles[0].box.size[1]", r"must be >= 1e-09, got 1e-12", True),
    ("obstacles-null", _set("obstacles", None), "obstacles", r"must be a list, got null \(write \[\] for none\)", True),
    ("name-number", _set("name", 2012), "name", r"must be a string, got 2012 \(an integer\) \(quote it\)", True),
    ("seed-negative", _set("seed", -1), "seed", r"must be >= 0", True),
    ("noise-negative", _set("camera", "noise", "std_px", -0.5), "camera.noise.std_px", r"must be >= 0", True),
    ("noise-null", _set("camera", "noise", None), "camera.noise", r"must be a mapping, got null", True),
    ("estimation-method", _set("estimation", {"method": "euler"}), "estimation.method",
     r"must be one of 'se3', 'rotvec'", True),
    ("control-dt", _set("control", {"dt": 30, "duration": 20}), "control.dt",
     r"must be less than control.duration = 20, got 30", False),
    ("control-unknown", _set("control", {"gain": 2}), "control.gain", r"unknown key", True),
]

RAW = [
    ("yaml-syntax", "name: [unclosed\ncamera: {}\n", "", r"^line 2, column \d+: invalid YAML: "),
    ("yaml-indent", "camera:\n  K: 1\n   x: 2\n", "", r"^line 3, column \d+: invalid YAML"),
    ("yaml-tab", "camera:\n\tK: 1\n", "", r"^line 2, column \d+: invalid YAML"),
    ("yaml-python-tag", "name: !!python/object/apply:os.system ['echo hacked']\n", "", r"^line 1, column \d+: invalid YAML"),
    ("empty", "", "", r"the scenario is empty"),
    ("only-comments", "# nothing here\n", "", r"the scenario is empty"),
    ("top-list", "- 1\n- 2\n", "", r"^line 1: must be a mapping, got \[1, 2\] \(a list of 2\)$"),
    ("top-scalar", "hello\n", "", r"must be a mapping, got 'hello'"),
    ("duplicate-key", yaml.safe_dump(BASE, sort_keys=False) + "seed: 3\n", "seed",
     r"duplicate key \(first given at line \d+\)"),
    ("unhashable-key", "? [a, b]\n: 1\n", "", r"invalid YAML"),
]


def _write_case(tmp_path, case_id, edit_or_text):
    f = tmp_path / f"{case_id}.yaml"
    if isinstance(edit_or_text, str):
        f.write_text(edit_or_text)
        return f, None
    d = copy.deepcopy(BASE)
    edit_or_text(d)
    f.write_text(yaml.safe_dump(d, sort_keys=False))
    return f, d


def test_corpus_is_large_enough():
    assert len(CORPUS) + len(RAW) >= 30
    assert len({c[0] for c in CORPUS + RAW}) == len(CORPUS) + len(RAW)


def _check_failure(capsys, f, path, problem):
    code, out, err = run(capsys, "validate", str(f))
    assert code == 2, err
    assert out == ""
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    prefix = f"FAIL {f}: "
    assert lines[0].startswith(prefix), err
    message = lines[0][len(prefix):]
    if path:
        assert message.startswith(path + ": "), message
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    e = info.value
    assert str(e) == message
    assert e.path == path
    problem_text = e.problem if path else message
    assert re.search(problem, problem_text), (problem, problem_text)
    return e


@pytest.mark.parametrize("case", CORPUS, ids=[c[0] for c in CORPUS])
def test_malformed_file_exits_2_naming_the_field(case, tmp_path, capsys):
    case_id, edit, path, problem, structural = case
    f, data = _write_case(tmp_path, case_id, edit)
    e = _check_failure(capsys, f, path, problem)
    assert e.line is not None  # every field of a file has a line
    if structural:
        # the one source of truth: the JSON Schema rejects what the validator rejects
        assert not jsonschema.Draft202012Validator(json_schema()).is_valid(data)


@pytest.mark.parametrize("case", RAW, ids=[c[0] for c in RAW])
def test_malformed_text_exits_2(case, tmp_path, capsys):
    case_id, text, path, problem = case
    f, _ = _write_case(tmp_path, case_id, text)
    _check_failure(capsys, f, path, problem)


def test_unreadable_files_exit_2(tmp_path, capsys):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(b"name: caf\xe9\n")
    missing = tmp_path / "missing.yaml"
    code, out, err = run(capsys, "validate", str(bad), str(missing), str(BASE_FILE))
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 2 and all(line.startswith("FAIL ") and "cannot read the file" in line
                                   for line in lines)
    assert out == "OK paper-sphere-points-obstacle: 1 sphere, 2 points, 1 obstacle\n"


def test_subprocess_never_shows_a_traceback(tmp_path):
    bad, _ = _write_case(tmp_path, "bad", _set("target", "spheres", 0, "radius", -2))
    syntax, _ = _write_case(tmp_path, "syntax", "camera: [\n")
    line = bad.read_text().splitlines().index("    radius: -2") + 1
    proc = subprocess.run([sys.executable, "-m", "vsplan", "validate", str(bad), str(syntax),
                           str(BASE_FILE)], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr + proc.stdout
    assert proc.stderr.splitlines() == [
        f"FAIL {bad}: target.spheres[0].radius: must be > 0, got -2 (line {line})",
        f"FAIL {syntax}: line 2, column 1: invalid YAML: while parsing a flow node expected the "
        "node content, but found '<stream end>'",
    ]
    assert proc.stdout == "OK paper-sphere-points-obstacle: 1 sphere, 2 points, 1 obstacle\n"


def test_a_named_pipe_without_a_writer_is_refused_not_waited_for(tmp_path):
    """A FIFO nobody writes to, as the scenario, the campaign spec or an image: exit 2 with
    one line naming it (opening it used to block forever)."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for argv in (["validate", fifo], ["campaign", fifo, "-o", tmp_path / "c"],
                 ["estimate", BASE_FILE, "--images", fifo, fifo]):
        proc = subprocess.run([sys.executable, "-m", "vsplan", *map(str, argv)],
                              capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert proc.returncode == 2, (argv, proc.stderr)
        assert len(proc.stderr.splitlines()) == 1 and str(fifo) in proc.stderr, proc.stderr


def test_a_named_pipe_whose_writer_comes_late_is_read(tmp_path):
    """The usual order (consumer first, producer after it): a writer that opens the FIFO
    0.5 s after vsplan did is waited for, and the scenario validates."""
    import threading
    import time

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)

    def write():
        time.sleep(0.5)
        fifo.write_bytes(BASE_FILE.read_bytes())

    writer = threading.Thread(target=write)
    writer.start()
    proc = subprocess.run([sys.executable, "-m", "vsplan", "validate", str(fifo)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    writer.join(10)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("OK "), proc.stdout


def test_executable_exits_with_the_jobs_code_and_everything_written(tmp_path):
    """`python -m vsplan plan|solve` ends by os._exit after flushing (cli.run skips the
    interpreter's teardown): the exit code, the whole printed report and OUT are all there,
    also with stdout closed early (a pipe to `head`)."""
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "vsplan", "plan", str(BASE_FILE), "-o", str(out)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[-1].startswith("min margins: ")  # the last line printed
    js = json.loads((out / "result.json").read_text())
    assert js["status"] == "success" and (out / "plan.csv").is_file()
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no staging left
    proc = subprocess.run([sys.executable, "-m", "vsplan", "plan", str(tmp_path / "none.yaml"),
                           "-o", str(out)], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1
    head = subprocess.Popen([sys.executable, "-m", "vsplan", "plan", str(BASE_FILE), "-o",
                             str(tmp_path / "piped")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=ROOT)
    head.stdout.readline()
    head.stdout.close()  # the reader went away: the job goes on, its code, no traceback
    _, err = head.communicate(timeout=300)
    assert head.returncode == 0 and err == b"", err
    assert json.loads((tmp_path / "piped" / "result.json").read_text())["status"] == "success"


def test_executable_under_a_profiler_exits_normally(tmp_path):
    """`python -m cProfile -o F -m vsplan plan ...`: the fast exit is skipped, so the profiler
    writes F at exit (it could not after os._exit), and the job's code is kept."""
    import pstats

    prof = tmp_path / "plan.prof"
    proc = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "vsplan",
                           "plan", str(BASE_FILE), "-o", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    stats = pstats.Stats(str(prof)).stats  # the profile is there and readable
    assert any(name == "plan_path" for (_, _, name) in stats)


# --- validate / schema / init ---------------------------------------------------------------------

def test_validate_shipped_directory(capsys):
    code, out, err = run(capsys, "validate", str(ROOT / "scenarios"))
    assert code == 0 and err == ""
    lines = out.splitlines()
    assert len(lines) == len(list((ROOT / "scenarios").glob("*.yaml"))) >= 6
    for line in lines:
        assert re.fullmatch(r"OK [\w-]+: \d+ spheres?, \d+ points?, \d+ obstacles?", line), line
    assert "OK paper-three-spheres: 3 spheres, 0 points, 0 obstacles" in lines


def test_validate_verbose_and_quiet(capsys):
    code, out, _ = run(capsys, "validate", "-v", str(BASE_FILE))
    assert code == 0
    assert re.search(r"^  initial  fov +[\d.]+ px .*needs >= 5", out, re.M)
    assert re.search(r"^  desired  clearance +11 length", out, re.M)  # box face at x = -11
    code, out, _ = run(capsys, "validate", "-q", str(BASE_FILE))
    assert (code, out) == (0, "")


def test_validate_empty_directory_and_no_files(tmp_path, capsys):
    code, _, err = run(capsys, "validate", str(tmp_path))
    assert code == 2 and "no *.yaml" in err
    code, _, err = run(capsys, "validate")  # a usage error is one line, like any input error
    assert code == 2 and err.count("\n") == 1 and "required: FILE" in err and "--help" in err


def test_schema_command(tmp_path, capsys):
    code, out, _ = run(capsys, "schema")
    assert code == 0
    schema = json.loads(out)
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema == json_schema()
    f = tmp_path / "s.json"
    assert run(capsys, "schema", "-o", str(f))[0] == 0
    assert json.loads(f.read_text()) == schema
    code, out, _ = run(capsys, "schema", "--markdown")
    assert code == 0 and "| `planner.margins.clearance` |" in out


def test_init_writes_a_valid_commented_scenario(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, _ = run(capsys, "init", "my scene")
    assert code == 0 and "my_scene.yaml" in out
    f = tmp_path / "my_scene.yaml"
    s = load_scenario(f)
    assert s.name == "my scene"
    text = f.read_text()
    assert text.startswith("# ") and "# polynomial degree" in text
    assert run(capsys, "validate", str(f))[0] == 0
    code, _, err = run(capsys, "init", "my scene")
    assert code == 2 and "exists" in err and f.read_text() == text
    assert run(capsys, "init", "other", "-o", str(f), "--force")[0] == 0
    assert load_scenario(f).name == "other"
    code, out, _ = run(capsys, "init", "x", "-o", "-")
    assert code == 0 and out.startswith("# A vsplan scenario")
    assert jsonschema.Draft202012Validator(json_schema()).is_valid(yaml.safe_load(out))
    gone = tmp_path / "no_such_dir" / "x.yaml"  # the message named the temporary file
    for argv in (("init", "x", "-o", str(gone)), ("generate", "-o", str(gone))):
        code, _, err = run(capsys, *argv)
        assert code == 2
        assert err == f"vsplan {argv[0]}: cannot write {gone}: No such file or directory\n"


def _subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sorted(action.choices)


def test_help_on_every_subcommand(capsys):
    commands = _subcommands()
    assert {"validate", "schema", "init"} <= set(commands)
    for cmd in commands:
        code, out, _ = run(capsys, cmd, "--help")
        assert code == 0 and out.startswith(f"usage: vsplan {cmd}"), cmd
    code, out, _ = run(capsys, "--help")
    assert code == 0 and all(cmd in out for cmd in commands)


def test_usage_errors_exit_2(capsys):
    assert run(capsys)[0] == 2  # no command: help, exit 2
    code, _, err = run(capsys, "no-such-command")
    assert code == 2 and "invalid choice" in err
    code, _, err = run(capsys, "init")
    assert code == 2 and "NAME" in err


SCENE = str(ROOT / "scenarios" / "paper_three_spheres.yaml")
CAMPAIGN_SPEC = str(ROOT / "scenarios" / "campaigns" / "robustness.yaml")
# Every file or directory argument of every command, given as '' or as a name longer than
# the file system's 255 bytes. '' used to mean the current directory ('plot', 'report',
# 'render -o' wrote ./initial.png) or ./out/<name> for 'solve -o'; the long name ended
# 'validate', 'plot' and 'init -o' as an internal error (OSError from Path.is_dir / exists).
PATH_ARGS = [
    (["validate", "{}"], "FILE"), (["schema", "-o", "{}"], "--output"),
    (["init", "x", "-o", "{}"], "--output"), (["estimate", "{}"], "FILE"),
    (["solve", "{}"], "FILE"), (["solve", SCENE, "-o", "{}"], "--output"),
    (["solve", SCENE, "--images", "{}", "b.png"], "--images"),
    (["plan", SCENE, "-o", "{}"], "--output"), (["render", SCENE, "-o", "{}"], "--output"),
    (["plot", "{}"], "OUT"), (["report", "{}"], "OUT"), (["generate", "-o", "{}"], "--output"),
    (["campaign", "{}"], "SPEC"), (["campaign", CAMPAIGN_SPEC, "-o", "{}"], "--output"),
]


@pytest.mark.parametrize("value", ["", "x" * 300], ids=["empty", "too_long"])
@pytest.mark.parametrize("argv, name", PATH_ARGS,
                         ids=[" ".join(a[:1] + a[2:]) for a, _ in PATH_ARGS])
def test_an_empty_or_too_long_path_exits_2_naming_the_argument(argv, name, value, tmp_path,
                                                                monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *(a.replace("{}", value) for a in argv))
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"argument {name}" in err or f"/{name}" in err, err
    assert "internal error" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written where '' would have pointed
