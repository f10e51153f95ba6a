"""Hostile input never hangs, blows up memory or ends in "internal error" (issue 20).

A fast subset of the seeded corpus (tests/fuzz_corpus.py; scripts/fuzz.py runs all of it):
~40 files through `vsplan validate` in-process, each exit 0 or 2 within a time bound, and an
exit 2 as one line naming the field; then a few `vsplan solve` subprocesses under a memory
cap (resource.setrlimit) and a time limit, each exit 0, 1 or 2 with its peak memory bounded.
"""

from __future__ import annotations

import os
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fuzz_corpus import corpus, fixed_cases

from vsplan.cli import main

ROOT = Path(__file__).resolve().parents[1]
CASES = corpus(320, seed=20)
N_FIXED = len(fixed_cases())
SUBSET = CASES[:N_FIXED] + CASES[N_FIXED::20]  # the findings and every 20th random mutation
MEMORY_CAP = 3 * 2**30  # address space of a solve subprocess (bytes)
# 'FAIL file: key.path[0].sub: problem' or a whole-file problem (line n, size, empty, ...)
FAIL_LINE = re.compile(r"FAIL [^\n]+?\.yaml: (?:[A-Za-z_][\w]*(?:\[\d+\]|\.(?:[\w]+|'.*'))*: |"
                       r"line \d+|invalid YAML|the scenario is empty|the file is larger|"
                       r"cannot read the file)")


def _write(tmp_path: Path, case) -> Path:
    path = tmp_path / f"{case.name}.yaml"
    path.write_text(case.text, encoding="utf-8", errors="surrogateescape")
    return path


@pytest.mark.parametrize("case", SUBSET, ids=[c.name for c in SUBSET])
def test_validate_exits_0_or_2_with_one_line(case, tmp_path, capsys):
    path = _write(tmp_path, case)
    t0 = time.perf_counter()
    code = main(["validate", str(path)])
    elapsed = time.perf_counter() - t0
    out, err = capsys.readouterr()
    assert "internal error" not in err and "Traceback" not in err and "Warning" not in err
    assert code in (0, 2), err
    if code == 2:
        assert len(err.splitlines()) == 1 and FAIL_LINE.match(err), err
    else:
        assert out.startswith("OK ") and err == ""
    assert elapsed < 20.0  # the largest (10,000 spheres) takes ~ 1 s


def _solve(path: Path, out: Path) -> tuple[int, str, float, int]:
    """(exit code, stderr, seconds, peak RSS bytes) of `vsplan solve` under the memory cap."""
    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))

    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "vsplan", "solve", str(path), "-o", str(out),
                             "--no-figures", "--time-limit", "60"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=env, preexec_fn=cap)
    try:
        err = proc.stderr.read()
        _, status, usage = os.wait4(proc.pid, 0)  # the child's own peak RSS (KiB on Linux)
        proc.returncode = os.waitstatus_to_exitcode(status)
    finally:
        if proc.returncode is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err, time.perf_counter() - t0, usage.ru_maxrss * 1024


# Valid files of issue 20 that reach the solver (its invalid ones are checked above).
@pytest.mark.parametrize("name", ["noise_50_50", "degree_1_1", "merge_key"])
def test_solve_is_bounded(name, tmp_path):
    case = next(c for c in CASES if c.name == name)
    code, err, elapsed, peak = _solve(_write(tmp_path, case), tmp_path / "out")
    print(f"{name}: exit {code} in {elapsed:.1f} s, peak RSS {peak / 2**20:.0f} MiB")
    assert code in (0, 1, 2), err
    assert "internal error" not in err and "Traceback" not in err
    if code == 2:
        assert len(err.splitlines()) == 1
    else:
        assert (tmp_path / "out" / "result.json").is_file()
    assert elapsed < 120.0 and peak < MEMORY_CAP
