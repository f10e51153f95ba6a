"""Ctrl-C, SIGTERM and --time-limit against a real `vsplan solve` subprocess.

OUT starts with an earlier run's files (marker contents). After a signal the job must exit
130 / 143 with OUT either exactly as it was or holding the new run complete (result.json and
every file it lists), never a mix, and no temporary file left. A time limit ends the job with
status 'timeout', a result.json and exit 1. The stop time is printed (scripts/fuzz.py measures
it); the assertion only bounds it loosely, as the machine may be loaded.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
THREE = ROOT / "scenarios" / "paper_three_spheres.yaml"
COURSE = ROOT / "scenarios" / "obstacle_course.yaml"
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
EARLIER = {"result.json": '{"earlier": true}\n', "plan.csv": "earlier\n",
           "figures/scene.png": "earlier\n", "figures/notes.txt": "mine\n"}


def _snapshot(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def _earlier_out(tmp_path: Path) -> Path:
    out = tmp_path / "out"
    for name, text in EARLIER.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    return out


def _assert_intact_or_complete(out: Path, before: dict) -> str:
    now = _snapshot(out)
    assert not [n for n in now if n.endswith(".tmp") or ".tmp" in Path(n).parts[0]], now.keys()
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []
    if now == before:
        return "intact"
    js = json.loads(now["result.json"])
    assert "earlier" not in js, "result.json changed but is not a new one"
    assert all(name in now for name in js["files"])
    stale = [n for n in now if n in EARLIER and now[n] == EARLIER[n].encode()
             and n not in ("figures/notes.txt",)]
    assert not stale, f"files of the earlier run left beside the new one: {stale}"
    return "complete"


def _signal_during(scene: Path, after_line: str, *, out: Path, delay_s: float, signum: int):
    """Start `vsplan solve`, wait for the progress line starting with after_line, wait
    delay_s, send signum; return (exit code, stop time s, stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "vsplan", "solve", str(scene), "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    for line in proc.stdout:
        if line.startswith(after_line):
            break
    time.sleep(delay_s)
    t0 = time.perf_counter()
    proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    return proc.returncode, time.perf_counter() - t0, err


# (scene, progress line after which the signal is sent, delay s): planning starts after the
# estimate line; the figures (~10 s) after the baseline line.
WHEN = {"planning": (COURSE, "estimate", 0.3), "figures": (THREE, "baseline", 0.5)}


@pytest.mark.parametrize("during, signum", [("planning", signal.SIGINT),
                                            ("planning", signal.SIGTERM),
                                            ("figures", signal.SIGTERM),
                                            ("figures", signal.SIGINT)])
def test_signal_leaves_out_intact(tmp_path, during, signum):
    out = _earlier_out(tmp_path)
    before = _snapshot(out)
    rc, stop_s, err = _signal_during(*WHEN[during][:2], out=out, delay_s=WHEN[during][2],
                                     signum=signum)
    print(f"{signal.Signals(signum).name} during {during}: stopped in {stop_s:.3f} s")
    code = 128 + signum
    assert "Traceback" not in err
    assert stop_s < 10.0
    if during == "planning":
        assert rc == code and "interrupted" in err, err
    assert rc in (code, 0), err  # 0: the job was already done (then OUT must be complete)
    state = _assert_intact_or_complete(out, before)
    assert state == ("intact" if rc == code else "complete")


TIME_LIMIT_SLACK_S = 0.25  # --time-limit T: the job ends by T + this


def test_time_limit_ends_with_status_timeout(tmp_path):
    out = _earlier_out(tmp_path)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "vsplan", "solve", str(COURSE), "-o", str(out),
                           "--time-limit", "0.5", "--no-figures"],
                          capture_output=True, text=True, env=ENV, timeout=120)
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 1, proc.stderr
    js = json.loads((out / "result.json").read_text())
    assert js["status"] == "timeout" and "time limit of 0.5 s" in js["reason"]
    assert sorted(js["files"]) == ["result.json"]
    assert _assert_intact_or_complete(out, {}) == "complete"
    assert not (out / "figures" / "scene.png").exists() and not (out / "plan.csv").exists()
    # The job (estimation onwards: total_s) stops within a re-raise tick and an IPOPT
    # iteration of the limit: 0.01-0.06 s past it measured (load 6); the process's own start,
    # validation and writing come on top, bounded loosely.
    assert js["timings"]["total_s"] <= 0.5 + TIME_LIMIT_SLACK_S, js["timings"]
    assert elapsed < 30.0


def test_deferred_holds_a_signal_until_the_commit_ends():
    from vsplan import stopping

    done = []
    with stopping.stop_guard():
        with pytest.raises(stopping.Interrupted) as info:
            with stopping.deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # the handler runs here, and must not raise
                done.append("committed")
        assert info.value.exit_code == 130
        assert done == ["committed"]
    stopping.reraise()  # the guard forgot the stop on exit: nothing is raised


def test_a_swallowed_time_limit_is_raised_again():
    """A library that catches the stop where the handler raised it (SWIG's argument
    conversion inside a CasADi call did: a 1 s limit ended 12 s late) cannot hide it."""
    from vsplan import stopping

    t0 = time.perf_counter()
    swallowed = []
    with pytest.raises(stopping.TimeLimitReached):
        with stopping.time_limit(0.2):
            try:
                time.sleep(2.0)
            except BaseException as exc:  # noqa: BLE001 - what the library does
                swallowed.append(type(exc).__name__)
            while time.perf_counter() - t0 < 5.0:  # more work after the swallowed stop
                sum(range(100))
    late = time.perf_counter() - t0 - 0.2
    print(f"swallowed {swallowed}, raised again {late:.3f} s after the limit")
    assert swallowed == ["TimeLimitReached"] and late < 1.0


def test_the_time_limit_does_not_cut_cleanup_short():
    """Re-raising stops while the stop is on its way up: a finally block runs to its end."""
    from vsplan import stopping

    cleaned = []
    with pytest.raises(stopping.TimeLimitReached):
        with stopping.time_limit(0.1):
            try:
                time.sleep(2.0)
            finally:
                t0 = time.perf_counter()
                while time.perf_counter() - t0 < 0.3:  # six ticks of 50 ms pass in here
                    sum(range(100))
                cleaned.append(True)
    assert cleaned == [True]
    time.sleep(0.2)  # no tick after the block: nothing is raised here


def test_a_stop_turned_into_another_error_exits_as_the_stop(monkeypatch, capsys):
    """Ctrl-C inside numpy's conversion of a CasADi DM came out as 'internal error:
    SystemError: DM.__array__ returned a result with an exception set' (exit 1)."""
    from vsplan import cli

    def interrupted_in_c_code(args):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # the handler raises Interrupted here
        except BaseException:  # noqa: BLE001 - what the C code does with it
            raise SystemError("<function DM.__array__> returned a result with an exception "
                              "set") from None
        return 0

    monkeypatch.setattr(cli, "_cmd_validate", interrupted_in_c_code)
    code = cli.main(["validate", str(THREE)])
    err = capsys.readouterr().err
    assert code == 130 and "interrupted by SIGINT" in err and "internal error" not in err, err
