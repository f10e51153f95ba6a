"""Hostile input never hangs, blows up memory or ends in "internal error" (issue 20).

A fast subset of the seeded corpus (tests/fuzz_corpus.py; scripts/fuzz.py runs all of it):
~40 files through `vsplan validate` in-process, each exit 0 or 2 within a time bound, and an
exit 2 as one line naming the field; then a few `vsplan solve` subprocesses under a memory
cap (resource.setrlimit) and a time limit, each exit 0, 1 or 2 with its peak memory bounded.
"""

from __future__ import annotations

import json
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
@pytest.mark.parametrize("name", ["noise_50_50", "degree_1_1", "merge_key", "noise_500_1000"])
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


THREE = ROOT / "scenarios" / "paper_three_spheres.yaml"
CAMPAIGN = ROOT / "scenarios" / "campaigns" / "robustness.yaml"
# Every numeric option of every command, with values that must be refused before any work
# (nan/inf/negative/huge: a render with --blur 1e9 asked for 60 GiB, --workers 100000 started
# 400 interpreters, --time-limit 1e300 overflowed the timer).
BAD_OPTIONS = [
    (["render", str(THREE), "-o", "{tmp}"], "--blur", ["nan", "inf", "-1", "1e9"]),
    (["render", str(THREE), "-o", "{tmp}"], "--noise", ["nan", "-2", "1e30"]),
    (["render", str(THREE), "-o", "{tmp}"], "--supersample", ["0", "100000", "2.5"]),
    (["render", str(THREE), "-o", "{tmp}"], "--seed", ["-1", "nan", str(2**63)]),
    (["estimate", str(THREE)], "--time-limit", ["0", "nan", "inf", "1e300"]),
    (["estimate", str(THREE)], "--accept-px", ["0", "nan", "1e300"]),
    (["solve", str(THREE), "-o", "{tmp}"], "--time-limit", ["-5", "1e300"]),
    (["plan", str(THREE), "-o", "{tmp}"], "--seed", ["-3", "1e3"]),
    (["generate", "-o", "{tmp}/g.yaml"], "--noise", ["nan", "inf", "-1", "1e9"]),
    (["generate", "-o", "{tmp}/g.yaml"], "--calibration-pct", ["nan", "inf", "-5"]),
    (["generate", "-o", "{tmp}/g.yaml"], "--rotation-deg", ["nan", "inf", "-10", "200"]),
    (["generate", "-o", "{tmp}/g.yaml"], "--spheres", ["-1", "1000000000", "x"]),
    (["campaign", str(CAMPAIGN), "-o", "{tmp}"], "--workers", ["0", "100000"]),
    (["campaign", str(CAMPAIGN), "-o", "{tmp}"], "--runs", ["0", "1000000000000"]),
    (["campaign", str(CAMPAIGN), "-o", "{tmp}"], "--timeout", ["nan", "inf", "-1", "1e300"]),
    (["campaign", str(CAMPAIGN), "-o", "{tmp}"], "--dask", ["local:0", "local:100000"]),
    (["campaign", str(CAMPAIGN), "-o", "{tmp}"], "--run", ["nomod:fn", "os:nope", "nocolon"]),
]


@pytest.mark.parametrize("argv, option, values", BAD_OPTIONS,
                         ids=[f"{a[0]}{o}" for a, o, _ in BAD_OPTIONS])
def test_bad_option_values_exit_2_naming_the_option(argv, option, values, tmp_path, capsys):
    for value in values:
        args = [a.replace("{tmp}", str(tmp_path / "out")) for a in argv]
        extra = [option, value, value] if option == "--rotation-deg" else [f"{option}={value}"]
        code = main(args + extra)
        _, err = capsys.readouterr()
        assert code == 2, (option, value, err)
        assert len(err.splitlines()) == 1 and option.lstrip("-").split("-")[0] in err, err
        assert "internal error" not in err
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_noise_too_large_for_a_sphere_fails_the_estimate_naming_the_cause(tmp_path, capsys):
    """std 500 px folds a sphere's noisy outline over itself (its s3 < 0): exit 1 naming the
    sphere and camera.noise.std_px, not 'internal error: need s3 > 0'."""
    text = THREE.read_text(encoding="utf-8")
    path = tmp_path / "noisy.yaml"
    path.write_text(re.sub(r"noise: .*", "noise: {std_px: 500, clip_px: 1000}", text))
    code = main(["estimate", str(path)])
    out, err = capsys.readouterr()
    assert code == 1 and "internal error" not in err, err
    assert "NOT converged" in out and "target.spheres[" in out
    assert "camera.noise.std_px = 500 px" in out
    assert main(["estimate", str(path), "--json"]) == 1
    est = json.loads(capsys.readouterr().out)  # nothing was fitted: no error against the truth
    assert est["converged"] is False and est["rotation_error_deg"] is None
    assert est["intrinsics"]["mode"] == "refine" and est["intrinsics"]["refined"] is False


def _png_header_only(path: Path, width: int, height: int) -> Path:
    """A PNG whose header announces width x height RGB pixels and holds no pixel data."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))
    return path


@pytest.mark.parametrize("size", [(20000, 20000), (801, 600)])
def test_an_oversized_image_exits_2_from_its_header(size, tmp_path, capsys):
    """A 20000 x 20000 header was an internal error (PIL's DecompressionBombError); the size
    is checked against camera.image_size (800 x 600) before any pixel is decoded."""
    png = str(_png_header_only(tmp_path / "big.png", *size))
    code = main(["estimate", str(THREE), "--images", png, png])
    _, err = capsys.readouterr()
    assert code == 2 and len(err.splitlines()) == 1 and "big.png" in err, err
    assert "internal error" not in err


def test_an_output_path_that_is_a_link_or_a_fifo_is_written_through(tmp_path, capsys):
    """`vsplan schema -o /dev/full` renamed its temp file over the device node (as root); a
    link to a file was replaced by a file. Now a FIFO / device is written in place, a link's
    target is replaced, a directory is refused (exit 2)."""
    import stat
    import threading

    target, link = tmp_path / "target.yaml", tmp_path / "link.yaml"
    target.write_text("old\n")
    link.symlink_to(target)
    assert main(["init", "linked", "-o", str(link), "--force"]) == 0
    assert link.is_symlink() and target.read_text().startswith("# A vsplan scenario")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    assert main(["schema", "-o", str(fifo)]) == 0
    reader.join(10)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and got[0].startswith(b"{")
    capsys.readouterr()
    assert main(["generate", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "is a directory" in err


def test_an_impossible_generator_request_names_the_option_to_change(tmp_path, capsys):
    """No rotation leaves no room for an obstacle between the cameras: the hint was 'ask for
    fewer entities' (of 3 spheres); it names the rotation now."""
    code = main(["generate", "--spheres", "3", "--obstacles", "1", "--rotation-deg", "0", "0",
                 "-o", str(tmp_path / "g.yaml")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "--rotation-deg" in err, err
    assert not (tmp_path / "g.yaml").exists()


@pytest.mark.parametrize("command", ["campaign", "solve", "render"])
def test_an_output_directory_that_is_a_file_exits_2(command, tmp_path, capsys):
    """`vsplan campaign SPEC -o FILE` was 'internal error: FileNotFoundError'."""
    taken = tmp_path / "taken"
    taken.write_text("mine\n")
    src = {"campaign": [str(CAMPAIGN), "--runs", "1"], "solve": [str(THREE), "--no-figures"],
           "render": [str(THREE)]}[command]
    for out in (taken, taken / "sub"):
        code = main([command, *src, "-o", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and len(err.splitlines()) == 1 and str(out) in err, err
    assert taken.read_text() == "mine\n"


_JOINT = ('<robot name="x"><link name="a"/><link name="b"/><joint name="j" type="revolute">'
          '<parent link="a"/>{child}<origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>'
          '<limit lower="{lo}" upper="1" velocity="{v}" effort="1"/></joint></robot>')
URDFS = {  # hand-written URDFs that were 'internal error' (exit 1) in validate
    "reversed_limits": _JOINT.format(child='<child link="b"/>', lo="2", v="1"),
    "text_velocity": _JOINT.format(child='<child link="b"/>', lo="-1", v="abc"),
    "no_child": _JOINT.format(child="", lo="-1", v="1"),
    "no_origin": _JOINT.format(child='<child link="b"/>', lo="-1", v="1").replace(
        '<origin xyz="0 0 0.1" rpy="0 0 0"/>', ""),
}


@pytest.mark.parametrize("case", sorted(URDFS))
def test_a_broken_urdf_exits_2_naming_robot_model(case, tmp_path, capsys):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(URDFS[case])
    scene = tmp_path / "arm.yaml"
    text = (ROOT / "scenarios" / "ur5_three_spheres.yaml").read_text(encoding="utf-8")
    scene.write_text(text.replace("model: ur5", f"model: {urdf}"))
    code = main(["validate", str(scene)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "robot.model: " in err, err
    assert "internal error" not in err
