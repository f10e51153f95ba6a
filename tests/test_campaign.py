"""vsplan.campaign: deterministic rows whatever the executor, faults recorded, resume, summary.

The machinery is tested with a cheap run function (``fake_run`` below, run by the sandboxes
like the real one): it reports what it received (K_estimated, noise, initial pose, seed) so
the rows' perturbation columns are checked against the scenario the run actually got, by
SciPy rotations and plain arithmetic against the base scene; faults (raise, hang, kill) are
injected by seed through an environment variable the sandboxes inherit. One small campaign
runs the real pipeline, and its estimation errors are re-derived by a direct estimation of the
scene rebuilt from the row's own columns. Wilson intervals are checked against a numerical
inversion of the score test (SciPy's brentq), not the closed form.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vsplan import campaign as cp
from vsplan.cli import main

ROOT = Path(__file__).resolve().parent.parent
THREE = ROOT / "scenarios" / "paper_three_spheres.yaml"
FAULTS_ENV, DELAY_ENV = "VSPLAN_TEST_FAULTS", "VSPLAN_TEST_DELAY"
FAKE = "test_campaign:fake_run"
N_RUNS = 10
FAULTS = {2: "raise", 5: "hang", 7: "crash"}  # run index -> injected fault
TIMEOUT_S = 1.5


# --- the cheap run function (executed in the sandboxes) ------------------------------------------

@lru_cache(maxsize=None)
def _base():
    from vsplan.scenario import load_scenario

    return load_scenario(THREE)


def fake_run(scenario, seed):
    """Report what the run received; misbehave when the environment says so for this seed."""
    faults = dict(item.split(":") for item in os.environ.get(FAULTS_ENV, "").split(",") if item)
    kind = faults.get(str(seed))
    if kind == "raise":
        raise RuntimeError("injected failure")
    if kind == "hang":
        time.sleep(3600)
    if kind == "crash":
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(float(os.environ.get(DELAY_ENV, "0")))
    print("a run that prints to stdout")  # must not disturb the sandbox protocol
    base = _base()
    Ke = scenario.camera.K_estimated
    rel = Rotation.from_matrix(scenario.initial.R @ base.initial.R.T)
    return {"status": "success" if seed % 3 else "infeasible",
            "got_seed": int(scenario.seed), "fx": Ke[0, 0], "fy": Ke[1, 1], "cx": Ke[0, 2],
            "cy": Ke[1, 2], "std_px": scenario.camera.noise.std_px,
            "clip_px": scenario.camera.noise.clip_px,
            "rot_from_base_deg": float(np.degrees(rel.magnitude())),
            "shift_from_base": float(np.linalg.norm(scenario.initial.t - base.initial.t)),
            "score": (seed % 1000) / 7.0}


fake_run.columns = ["got_seed", "fx", "fy", "cx", "cy", "std_px", "clip_px", "rot_from_base_deg",
                    "shift_from_base", "score"]


# --- helpers ------------------------------------------------------------------------------------

def _spec(tmp_path: Path, runs: int = N_RUNS, seed: int = 11, **extra) -> Path:
    rel = os.path.relpath(THREE, tmp_path)  # scenario paths are relative to the spec file
    text = (f"name: tiny\nseed: {seed}\nruns: {runs}\nscenario: {rel}\ntimeout_s: {TIMEOUT_S}\n"
            "perturbation:\n  noise_std_px: [0.2, 0.8]\n  noise_clip_px: 1.5\n"
            "  calibration_pct: [1, 4]\n  initial_rotation_deg: 3\n  initial_translation: 0.5\n")
    text += "".join(f"{k}: {v}\n" for k, v in extra.items())
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    return path


def _fault_env(seed: int = 11) -> str:
    return ",".join(f"{cp.run_streams(seed, i)[1]}:{kind}" for i, kind in FAULTS.items())


def _comparable(rows):
    return sorted(({k: v for k, v in r.items() if k not in cp.TIME_COLUMNS} for r in rows),
                  key=lambda r: r["index"])


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """The faulty campaign on the local pool (2 sandboxes), once for the module."""
    tmp = tmp_path_factory.mktemp("local")
    spec = _spec(tmp)
    os.environ[FAULTS_ENV] = _fault_env()
    try:
        stream = io.StringIO()
        t0 = time.monotonic()
        res = cp.run_campaign(cp.load_campaign(spec), tmp / "out", workers=2, run_fn=FAKE,
                              progress=stream)
        wall = time.monotonic() - t0
    finally:
        del os.environ[FAULTS_ENV]
    header, rows = cp.read_runs(tmp / "out" / "runs.csv")
    return {"tmp": tmp, "spec": spec, "res": res, "header": header, "rows": rows,
            "progress": stream.getvalue(), "wall": wall}


# --- the local pool: faults recorded, the campaign goes on -------------------------------------

def test_local_pool_records_faults_and_goes_on(local_run):
    rows = {r["index"]: r for r in local_run["rows"]}
    assert sorted(rows) == list(range(N_RUNS)) and len(local_run["rows"]) == N_RUNS
    assert local_run["header"] == cp.columns_of(FAKE)
    assert rows[2]["status"] == "error" and rows[2]["reason"] == "RuntimeError: injected failure"
    assert rows[5]["status"] == "timeout"
    assert rows[5]["reason"] == f"no answer within {TIMEOUT_S:g} s"
    assert rows[5]["elapsed_s"] >= TIMEOUT_S
    assert rows[7]["status"] == "crashed" and "killed by SIGKILL" in rows[7]["reason"]
    for i, r in rows.items():
        assert r["seed"] == cp.run_streams(11, i)[1]
        if i in FAULTS:  # fault rows still carry the run's perturbation
            assert r["tries"] >= 1 and r["calib_error_pct"] is not None and r["fx"] is None
        else:
            assert r["status"] == ("success" if r["seed"] % 3 else "infeasible")
            assert r["got_seed"] == r["seed"]
    summary = local_run["res"].summary["overall"]
    assert summary["faults"]["count"] == 3 and summary["runs"] == N_RUNS
    assert summary["status_counts"]["timeout"] == 1
    last = local_run["progress"].strip().splitlines()[-1]
    assert f"{N_RUNS}/{N_RUNS} runs" in last and "3 faults" in last and last.endswith("done")
    out = local_run["tmp"] / "out"
    assert json.loads((out / "summary.json").read_text())["runs_recorded"] == N_RUNS
    for name in ("success_vs_calibration.png", "success_vs_noise.png", "hist_times.png"):
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rows_record_the_perturbation_the_run_received(local_run):
    base = cp.load_campaign(local_run["spec"]).scenes[0]
    K = np.array(base.data["camera"]["K"])
    ok = [r for r in local_run["rows"] if r["fx"] is not None]
    assert len(ok) == N_RUNS - len(FAULTS)
    for r in ok:
        for key, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            pct = 100 * (r[key] / K[i, j] - 1)
            assert pct == pytest.approx(r[f"calib_{key}_pct"], abs=1e-9)
            assert 1 - 1e-9 <= abs(pct) <= 4 + 1e-9
        assert r["std_px"] == r["noise_std_px"] and 0.2 <= r["std_px"] <= 0.8
        assert r["clip_px"] == 1.5
        assert r["rot_from_base_deg"] == pytest.approx(r["initial_rotation_deg"], abs=1e-7)
        assert r["shift_from_base"] == pytest.approx(r["initial_translation"], abs=1e-9)
        assert r["initial_rotation_deg"] <= 3 and r["initial_translation"] <= 0.5
    # Independent draws: the perturbations differ between runs.
    assert len({r["calib_fx_pct"] for r in ok}) == len(ok)


# --- Dask: the same rows -------------------------------------------------------------------------

def test_dask_local_cluster_gives_identical_rows(local_run, tmp_path):
    os.environ[FAULTS_ENV] = _fault_env()
    try:
        res = cp.run_campaign(cp.load_campaign(local_run["spec"]), tmp_path / "dask",
                              dask="local:2", run_fn=FAKE, progress=False, figures=False)
    finally:
        del os.environ[FAULTS_ENV]
    assert res.complete and res.ran == N_RUNS
    _, rows = cp.read_runs(tmp_path / "dask" / "runs.csv")
    assert _comparable(rows) == _comparable(local_run["rows"])


def test_parse_dask_addresses():
    assert cp.parse_dask("local:3") == ("local", 3)
    assert cp.parse_dask("tcp://10.0.0.5:8786") == ("remote", "tcp://10.0.0.5:8786")
    assert cp.parse_dask("tls://[::1]:8786") == ("remote", "tls://[::1]:8786")
    # a port beyond 65535 or no host: Dask retried for 30 s, then 'cannot write the results'
    for bad in ("local:0", "local:x", "10.0.0.5:8786", "tcp://10.0.0.5:99999", "tcp://:8786"):
        with pytest.raises(ValueError, match="--dask"):
            cp.parse_dask(bad)


def test_an_unreachable_scheduler_is_named_not_a_write_failure(local_run, tmp_path, capsys,
                                                                monkeypatch):
    """Client's connection error (it was reported as 'cannot write the results to OUT',
    exit 1) is one line naming the address, exit 2."""
    import distributed

    def refuse(address, timeout):
        raise OSError(f"Timed out trying to connect to {address} after {timeout} s")

    monkeypatch.setattr(distributed, "Client", refuse)
    code = main(["campaign", str(local_run["spec"]), "-o", str(tmp_path / "o"), "--runs", "1",
                 "--dask", "tcp://127.0.0.1:1", "--run", FAKE])
    err = capsys.readouterr().err
    assert code == 2 and err == ("vsplan campaign: --dask tcp://127.0.0.1:1: cannot connect to "
                                 "the scheduler: Timed out trying to connect to "
                                 "tcp://127.0.0.1:1 after 30 s\n")
    # the failed connection left a header-only runs.csv: a corrected rerun (here local) into
    # the same OUT starts afresh instead of asking for --resume
    monkeypatch.undo()
    code = main(["campaign", str(local_run["spec"]), "-o", str(tmp_path / "o"), "--runs", "1",
                 "--run", FAKE, "--workers", "1"])
    assert code == 0, capsys.readouterr().err
    assert len(cp.read_runs(tmp_path / "o" / "runs.csv")[1]) == 1


def test_a_dask_scheme_dask_lacks_is_an_input_error(local_run, tmp_path, capsys):
    """Client raises ValueError for an unknown scheme (it ended as an internal error, exit 1)."""
    code = main(["campaign", str(local_run["spec"]), "-o", str(tmp_path / "o"), "--runs", "1",
                 "--dask", "foo://127.0.0.1:1", "--run", FAKE])
    err = capsys.readouterr().err
    assert code == 2 and "--dask foo://127.0.0.1:1" in err and len(err.splitlines()) == 1, err


# --- resume after an interruption ----------------------------------------------------------------

def test_resume_after_a_kill_completes_without_duplicates(local_run, tmp_path):
    spec, out = local_run["spec"], tmp_path / "out"
    env = {**os.environ, FAULTS_ENV: _fault_env(), DELAY_ENV: "0.3",
           "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    code = (f"from vsplan import campaign as cp; cp.run_campaign(cp.load_campaign({str(spec)!r}), "
            f"{str(out)!r}, workers=1, run_fn={FAKE!r}, progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code], env=env)
    csv_path = out / "runs.csv"
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            if csv_path.exists() and len(csv_path.read_text().splitlines()) >= 1 + 2:
                break
            assert proc.poll() is None, "the campaign ended before it could be interrupted"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    before = csv_path.read_text()
    n_before = len(before.splitlines()) - 1
    assert 2 <= n_before < N_RUNS
    with open(csv_path, "a") as f:  # a line torn by the crash, as a kill mid-write leaves it
        f.write("9,paper-three-sph")
    c = cp.load_campaign(spec)
    with pytest.raises(cp.CampaignError, match="exists: continue it with --resume"):
        cp.run_campaign(c, out, run_fn=FAKE, progress=False)
    (tmp_path / "other").mkdir()
    other = cp.load_campaign(_spec(tmp_path / "other", seed=12))
    with pytest.raises(cp.CampaignError, match="holds another campaign"):
        cp.run_campaign(other, out, run_fn=FAKE, progress=False, resume=True)
    os.environ[FAULTS_ENV] = _fault_env()
    try:
        res = cp.run_campaign(c, out, workers=2, run_fn=FAKE, progress=False, resume=True,
                              figures=False)
    finally:
        del os.environ[FAULTS_ENV]
    assert res.complete and res.ran == N_RUNS - n_before
    text = csv_path.read_text()
    assert text.startswith(before)  # the rows written before the kill are untouched
    _, rows = cp.read_runs(csv_path)
    assert sorted(r["index"] for r in rows) == list(range(N_RUNS))  # none missing, none twice
    assert _comparable(rows) == _comparable(local_run["rows"])  # = the uninterrupted campaign


def test_cli_campaign(local_run, tmp_path, capsys):
    spec = local_run["spec"]
    out = local_run["tmp"] / "out"
    # Everything is recorded: --resume runs nothing and reports the summary.
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["campaign", str(spec), "-o", str(out), "--resume", "--run", FAKE])
    assert code == 0
    assert f"{N_RUNS}/{N_RUNS} runs recorded (0 now)" in buf.getvalue()
    assert "success" in buf.getvalue() and "baseline" in buf.getvalue()
    assert main(["campaign", str(spec), "-o", str(out), "--run", FAKE]) == 2
    assert "--resume" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("seed: 1\nruns: 3\nscenario: x.yaml\nperturbation:\n  calibration_pct: 60\n")
    assert main(["campaign", str(bad), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "perturbation.calibration_pct: must be <= 49, got 60 (line 5)" in err
    assert main(["campaign", str(spec), "--dask", "somewhere", "-o", str(tmp_path / "o")]) == 2
    capsys.readouterr()
    huge = tmp_path / "huge.yaml"  # read whole, it was a MemoryError (/dev/zero: no end)
    huge.write_text("seed: 1\n" + "#" * 2**20 + "\n")
    assert main(["campaign", str(huge), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "huge.yaml: the file is larger than 524288 bytes" in err


# A recorded runs.csv edited by hand or damaged: --resume refuses it, exit 2 naming the row,
# before any run (a duplicated run was counted twice in summary.json; a field over csv's
# 128 KiB limit was an internal error, a directory named runs.csv 'cannot write the results').
DAMAGED_RUNS = {
    "duplicate": (lambda head, rows: head + rows + rows[:1], "run 0 is recorded twice"),
    "index_out_of_range": (lambda head, rows: head + ["99" + rows[0][1:]] + rows[1:],
                           "index 99 is not a run of this campaign (0 to 9)"),
    "index_not_a_number": (lambda head, rows: head + ["nan" + rows[0][1:]] + rows[1:],
                           "index nan is not a run of this campaign"),
    "huge_field": (lambda head, rows: head + [rows[0].rstrip("\n") + "x" * 200000 + "\n"],
                   "line 2: not a runs.csv row (field larger than field limit"),
    "a_directory": (None, "runs.csv: cannot read the runs: Is a directory"),
}


@pytest.mark.parametrize("damage", DAMAGED_RUNS)
def test_resume_refuses_a_damaged_runs_csv(local_run, damage, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(local_run["tmp"] / "out", out)
    edit, message = DAMAGED_RUNS[damage]
    runs = out / "runs.csv"
    lines = runs.read_text().splitlines(keepends=True)
    rows = sorted(lines[1:], key=lambda line: int(line.split(",")[0]))
    if edit is None:
        runs.unlink()
        runs.mkdir()
    else:
        runs.write_text("".join(edit(lines[:1], rows)))
    before = sorted(p.name for p in out.iterdir())
    code = main(["campaign", str(local_run["spec"]), "-o", str(out), "--resume", "--run", FAKE])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert sorted(p.name for p in out.iterdir()) == before  # nothing run, nothing written


def test_resume_reads_a_line_torn_inside_a_utf8_character(local_run, tmp_path, capsys):
    """A kill mid-write may cut a row inside a multi-byte character ('°'): the torn line is
    dropped on bytes, the recorded runs are kept and the resume goes on (it was exit 2)."""
    out = tmp_path / "out"
    shutil.copytree(local_run["tmp"] / "out", out)
    runs = out / "runs.csv"
    with open(runs, "ab") as f:
        f.write("9,F° ".encode()[:-2])  # ends inside the two bytes of '°'
    code = main(["campaign", str(local_run["spec"]), "-o", str(out), "--resume", "--run", FAKE])
    assert code == 0, capsys.readouterr().err
    assert len(cp.read_runs(runs)[1]) == N_RUNS


def test_resume_names_columns_of_another_vsplan_version(local_run, tmp_path, capsys):
    """A campaign recorded by a vsplan with other runs.csv columns: exit 2 naming the column,
    not 'another campaign' (it is the same spec), and nothing run or written."""
    out = tmp_path / "out"
    shutil.copytree(local_run["tmp"] / "out", out)
    man = out / "campaign.json"
    old = json.loads(man.read_text())
    dropped = old["columns"].pop()
    man.write_text(json.dumps(old))
    before = sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir())
    code = main(["campaign", str(local_run["spec"]), "-o", str(out), "--resume", "--run", FAKE])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "written by a vsplan version with other columns" in err and dropped in err, err
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir()) == before


# --- the spec ----------------------------------------------------------------------------------

@pytest.mark.parametrize("text, message", [
    ("runs: 3\nscenario: a.yaml\n", r"seed: required key is missing"),
    ("seed: 1\nruns: 3\n", r"give exactly one of 'scenario' or 'generator' or 'scenes'"),
    ("seed: 1\nruns: 3\ngenerator: {spheres: 2}\n", r"generator: n_spheres, n_points"),
    ("seed: 1\nruns: 3\nscenario: missing.yaml\n", r"scenario: .*missing.yaml: cannot read"),
    ("seed: 1\nruns: 3\ngenerator: {}\nperturbation: {noise_std_px: [2, 1]}\n",
     r"perturbation.noise_std_px: must have lo <= hi, got \[2, 1\] \(line 4\)"),
    ("seed: 1\nruns: 3\ngenerator: {}\nperturbaton: {}\n",
     r"perturbaton: unknown key \(did you mean 'perturbation'\?\)"),
    ("seed: 1\nruns: 3\nscenes: [{generator: {}}, {generator: {}}]\n", r"scenes\[1\].name: "),
])
def test_spec_errors_name_the_field(tmp_path, text, message):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(cp.CampaignError, match=message):
        cp.load_campaign(path)


def test_spec_scenes_and_indices(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(f"seed: 5\nruns: 4\nscenes:\n  - scenario: {THREE}\n"
                    "  - {generator: {spheres: 1, points: 2, obstacles: 1}, runs: 2}\n")
    c = cp.load_campaign(path)
    assert c.total == 6 and [s.runs for s in c.scenes] == [4, 2]
    assert [c.locate(i) for i in (0, 3, 4, 5)] == [(0, 0), (0, 3), (1, 0), (1, 1)]
    assert c.scenes[1].name == "generated-1s-2p-1o"
    # A run depends on (seed, index) only; every stream differs between runs.
    a, b = cp.run_streams(5, 4), cp.run_streams(5, 4)
    assert a[1:] == b[1:] and a[0].random() == b[0].random()
    assert len({cp.run_streams(5, i)[1] for i in range(50)}) == 50


# --- summary -----------------------------------------------------------------------------------

@pytest.mark.parametrize("k, n", [(0, 10), (3, 10), (10, 10), (57, 200), (1, 1)])
def test_wilson_interval_inverts_the_score_test(k, n):
    import scipy.optimize
    import scipy.stats

    z = scipy.stats.norm.ppf(0.975)
    def score(p):  # the score statistic of H0: proportion = p
        return (k / n - p) / np.sqrt(p * (1 - p) / n)

    lo, hi = cp.wilson_interval(k, n)
    # The interval is {p : |score(p)| <= z}: its ends solve |score| = z (or are 0, 1).
    eps = 1e-12
    lo_ref = 0.0 if k == 0 else scipy.optimize.brentq(lambda p: score(p) - z, eps,
                                                      min(k / n, 1 - eps), xtol=1e-14)
    hi_ref = 1.0 if k == n else scipy.optimize.brentq(lambda p: score(p) + z, max(k / n, eps),
                                                      1 - eps, xtol=1e-14)
    assert lo == pytest.approx(lo_ref, abs=1e-9) and hi == pytest.approx(hi_ref, abs=1e-9)
    assert cp.wilson_interval(0, 0) is None


def test_summary_counts_violations_per_executor():
    rows = [{"index": i, "scene": "s", "status": st, "track_violations": tv, "base_violations": bv,
             "track_violation_kinds": tk, "base_violation_kinds": bk, "elapsed_s": float(i)}
            for i, (st, tv, bv, tk, bk) in enumerate([
                ("success", 0, 2, None, "occlusion"), ("tracking_failed", 1, 1, "fov", "fov"),
                ("success", 0, 0, None, None), ("infeasible", None, 3, None, "collision;fov"),
                ("timeout", None, None, None, None)])]
    c = cp.Campaign("t", 1, (cp.Scene("s", 5),), {})
    s = cp.summarize(c, rows)["overall"]
    assert s["success"]["count"] == 2 and s["success"]["n"] == 5
    assert s["faults"]["count"] == 1
    v = s["violations"]
    assert (v["vsplan"]["count"], v["vsplan"]["n"]) == (1, 3)
    assert (v["baseline"]["count"], v["baseline"]["n"]) == (3, 4)
    assert v["baseline"]["by_kind"]["fov"]["count"] == 2
    assert v["paired"] == {"n": 3, "vsplan": 1, "baseline": 2}
    assert s["run_time_s"]["max"] == 4.0 and s["run_time_s"]["p50"] == 2.0


# --- the real pipeline (one small campaign) ------------------------------------------------------

def test_real_pipeline_campaign(tmp_path):
    from vsplan.estimation import estimate_relative_pose
    from vsplan.scenario import Noise, load_scenario

    spec = tmp_path / "real.yaml"
    spec.write_text(f"name: real\nseed: 3\nruns: 1\nscenario: {THREE}\n"
                    "perturbation: {noise_std_px: 0.5, calibration_pct: [0, 5]}\n")
    res = cp.run_campaign(cp.load_campaign(spec), tmp_path / "out", workers=1, progress=False,
                          figures=False)
    assert res.complete
    _, rows = cp.read_runs(tmp_path / "out" / "runs.csv")
    base = load_scenario(THREE)
    for r in rows:
        assert r["status"] in ("success", "infeasible", "plan_failed", "estimation_failed",
                               "tracking_failed"), r["reason"]
        assert isinstance(r["base_violations"], int) and r["est_converged"] is True
        if r["plan_status"] == "success":
            assert isinstance(r["track_violations"], int) and r["plan_solve_time_s"] > 0
        # Rebuild the run's scene from its own columns and estimate directly.
        K = base.camera.K.copy()
        Ke = K.copy()
        for key, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            Ke[i, j] = K[i, j] * (1 + r[f"calib_{key}_pct"] / 100)
        s = replace(base, seed=r["seed"], camera=replace(
            base.camera, K_estimated=Ke, noise=Noise(r["noise_std_px"], base.camera.noise.clip_px)))
        est = estimate_relative_pose(s, r["seed"])
        assert est.rotation_error_deg == pytest.approx(r["est_rotation_error_deg"], rel=1e-6)
        assert est.translation_error == pytest.approx(r["est_translation_error"], rel=1e-6)
        # the believed intrinsics: those of the direct estimate, their error against the true K
        assert r["est_intrinsics"] == ("refined" if est.intrinsics.get("refined") else "kept")
        for key, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            assert r[f"est_{key}"] == pytest.approx(est.K[i, j], rel=1e-9)
            assert r[f"est_{key}_error"] == pytest.approx(est.K[i, j] - K[i, j], abs=1e-9)
        # the plan of the believed scene, made here and not in the campaign's sandbox, spends
        # the same solver iterations (planner.iteration_budget decides, not the wall clock)
        from vsplan.pipeline import believed_scenario
        from vsplan.planner import plan_scenario

        plan = plan_scenario(believed_scenario(s, est), est.initial, est.desired)
        assert (plan.status, plan.budget["iterations"]) == (r["plan_status"], r["plan_iterations"])
    v = res.summary["overall"]["violations"]
    assert v["baseline"]["n"] == 1
    k = res.summary["overall"]["estimation"]["intrinsics_abs_error_px"]["fx"]
    assert k["n"] == 1 and k["max"] == pytest.approx(abs(rows[0]["est_fx_error"]))


# --- --runs: a quick look; a resume must keep it -------------------------------------------------

def test_runs_override_and_resume_mismatch(tmp_path, capsys):
    """--runs 3 records 3 runs of the 10-run spec; --resume with --runs 4 is refused (exit 2,
    one line naming both counts); --runs 0 and an unknown flag exit 2 with one line."""
    spec, out = _spec(tmp_path), tmp_path / "quick"
    assert main(["campaign", str(spec), "-o", str(out), "--runs", "3", "--workers", "1",
                 "--run", FAKE]) == 0
    _, rows = cp.read_runs(out / "runs.csv")
    assert sorted(r["index"] for r in rows) == [0, 1, 2]
    capsys.readouterr()
    assert main(["campaign", str(spec), "-o", str(out), "--runs", "4", "--resume",
                 "--run", FAKE]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "recorded with 3 runs per scene" in err[0] and "asks for 4" in err[0]
    assert len(cp.read_runs(out / "runs.csv")[1]) == 3  # nothing written
    for bad in (["--runs", "0"], ["--runs", "x"], ["--bogus-flag"]):
        assert main(["campaign", str(spec), "-o", str(tmp_path / "bad"), *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0]
