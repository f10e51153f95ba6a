"""Run the whole fuzz corpus (tests/fuzz_corpus.py) through `vsplan solve`, one subprocess per case.

Usage: python scripts/fuzz.py [--cases 320] [--seed 20] [--time-limit 20] [--jobs 1] [--keep DIR]
                             [--command solve|plan|estimate|render]
       python scripts/fuzz.py --stop-trials 10     (Ctrl-C / SIGTERM stop times)
       python scripts/fuzz.py --limit-trials 6     (how late --time-limit lands)

Each case runs as `vsplan solve FILE -o OUT --no-figures --time-limit T` (or the --command's
equivalent) under a memory cap
(RLIMIT_AS, --memory-gib) and a wall-clock bound (T + 60 s). Prints the counts by outcome
(exit code, and the result.json status for exit 1), the slowest cases, the peak memory
(the child's own maximum RSS), and every case that broke the contract: an exit code other
than 0/1/2, "internal error" or a traceback, an exit 2 that is not one line, a hang.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from fuzz_corpus import corpus  # noqa: E402


def _argv(command: str, path: Path, out: Path, time_limit: float) -> list[str]:
    """The vsplan command line of one case."""
    limit = ["--time-limit", str(time_limit)]
    return {"solve": ["solve", str(path), "-o", str(out), "--no-figures", "--no-report", *limit],
            "plan": ["plan", str(path), "-o", str(out), *limit],
            "estimate": ["estimate", str(path), *limit],
            "render": ["render", str(path), "-o", str(out)]}[command]


def run_case(case, work: Path, time_limit: float, memory: int, command: str = "solve") -> dict:
    """Run one case in a subprocess; its outcome, time, peak RSS and any contract breach."""
    path = work / f"{case.name}.yaml"
    path.write_text(case.text, encoding="utf-8", errors="surrogateescape")
    out = work / f"{case.name}.out"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))

    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "vsplan", *_argv(command, path, out, time_limit)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=cap)
    watchdog = threading.Timer(time_limit + 60, proc.kill)  # a hang is killed and reported
    watchdog.start()
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)  # the child's own peak RSS
    watchdog.cancel()
    elapsed = time.perf_counter() - t0
    code = proc.returncode = os.waitstatus_to_exitcode(status)
    hung = code == -9 and elapsed >= time_limit + 60
    status = ""
    if code == 1 and (out / "result.json").is_file():
        status = json.loads((out / "result.json").read_text())["status"]
    problems = []
    if hung:
        problems.append("hang")
    if code not in (0, 1, 2):
        problems.append(f"exit {code}")
    if "internal error" in err or "Traceback" in err:
        problems.append("internal error")
    if code == 2 and len(err.splitlines()) != 1:
        problems.append(f"exit 2 with {len(err.splitlines())} lines")
    if code in (0, 1) and command in ("solve", "plan"):
        problems += _result_breaches(out / "result.json", code, command)
    return {"name": case.name, "code": code, "status": status, "seconds": elapsed,
            "rss_mib": usage.ru_maxrss / 1024,
            "problems": problems, "stderr": err.strip().splitlines()[-1:] if err else []}


def _result_breaches(path: Path, code: int, command: str) -> list[str]:
    """A success that is not one, or a failure whose result.json says success."""
    if not path.is_file():
        return [f"exit {code} without result.json"]
    js = json.loads(path.read_text())
    if (code == 0) != (js["status"] == "success"):
        return [f"exit {code} with status {js['status']}"]
    if code == 1:
        return []
    plan, run = js.get("plan") or {}, js.get("tracking") or {}
    bad = []
    if not plan.get("success") or not (plan.get("dense_check") or {}).get("satisfied"):
        bad.append("success without a densely verified plan")
    stopped = ("Exceeded", "Infeasible", "Failed", "Error", "Too_Small", "Invalid",
               "Not_Enough", "Diverging", "Stop")  # IPOPT / sqpmethod statuses of no solution
    if any(word in str(plan.get("solver_status")) for word in stopped):
        bad.append(f"success with solver status {plan.get('solver_status')}")
    if command == "solve" and (not run.get("success") or run.get("violations")):
        bad.append("success without a clean tracking run")
    return bad


def limit_overshoot(trials: int, work: Path) -> list[tuple[float, float, str]]:
    """(limit s, stage time s, status) of `vsplan solve --time-limit` on a heavy generated
    scene (8 spheres, 4 points, 4 obstacles, collocation 60, visibility): how late the limit
    lands. The stage time is the sum of the progress lines' times after validation."""
    import re

    sys.path.insert(0, str(ROOT))
    from vsplan.generate import generate_data, generated_yaml

    scene = work / "heavy.yaml"
    scene.write_text(generated_yaml(generate_data(8, 4, 4, 3), comments=False)
                     + "planner: {collocation: 60, visibility: true}\n", encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    out = []
    for k in range(trials):
        limit = 0.5 + 3.5 * k / max(trials - 1, 1)
        proc = subprocess.run([sys.executable, "-m", "vsplan", "solve", str(scene), "-o",
                               str(work / f"limit{k}"), "--no-figures", "--no-report",
                               "--time-limit", f"{limit:.3f}"], capture_output=True, text=True,
                              env=env, timeout=600)
        times = [float(m.group(2)) for m in re.finditer(r"^(\w+)\s+([\d.]+) s ", proc.stdout, re.M)
                 if m.group(1) not in ("validate", "write", "detect")]
        status = json.loads((work / f"limit{k}" / "result.json").read_text())["status"]
        out.append((limit, sum(times), status))
    return out


def stop_times(trials: int, work: Path) -> list[tuple[str, float, float, int]]:
    """(signal, delay s, stop time s, exit code) of `vsplan solve` on the obstacle course,
    SIGINT and SIGTERM in turn, sent `delay` after the estimate line (during planning)."""
    import signal

    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    scene = ROOT / "scenarios" / "obstacle_course.yaml"
    out = []
    for k in range(trials):
        signum = (signal.SIGINT, signal.SIGTERM)[k % 2]
        delay = 0.2 + 2.8 * k / max(trials - 1, 1)
        proc = subprocess.Popen([sys.executable, "-m", "vsplan", "solve", str(scene), "-o",
                                 str(work / f"stop{k}"), "--no-figures"], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True, env=env)
        for line in proc.stdout:
            if line.startswith("estimate"):
                break
        time.sleep(delay)
        t0 = time.perf_counter()
        proc.send_signal(signum)
        proc.communicate(timeout=120)
        out.append((signal.Signals(signum).name, delay, time.perf_counter() - t0, proc.returncode))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=320)
    ap.add_argument("--seed", type=int, default=20)
    ap.add_argument("--time-limit", type=float, default=20.0)
    ap.add_argument("--memory-gib", type=float, default=3.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--keep", metavar="DIR", help="keep the files and outputs in DIR")
    ap.add_argument("--stop-trials", type=int, default=0, metavar="N",
                    help="instead: measure the stop time of N interrupted solves (SIGINT and "
                    "SIGTERM in turn, during planning)")
    ap.add_argument("--limit-trials", type=int, default=0, metavar="N",
                    help="instead: measure how late --time-limit lands, N limits in 0.5-4 s")
    ap.add_argument("--command", choices=("solve", "plan", "estimate", "render"), default="solve",
                    help="the command each case runs (default solve)")
    args = ap.parse_args()
    work = Path(args.keep or tempfile.mkdtemp(prefix="vsplan-fuzz-"))
    work.mkdir(parents=True, exist_ok=True)
    if args.limit_trials:
        rows = limit_overshoot(args.limit_trials, work)
        for limit, used, status in rows:
            print(f"--time-limit {limit:5.2f} s: stages {used:6.2f} s, over by {used - limit:+.2f} s"
                  f" ({status})")
        worst = max(used - limit for limit, used, status in rows if status == "timeout")
        print(f"worst overshoot {worst:+.2f} s over {len(rows)} limits (load average "
              f"{os.getloadavg()[0]:.1f})")
        return 0 if worst < 1.0 else 1
    if args.stop_trials:
        rows = stop_times(args.stop_trials, work)
        for name, delay, stop, code in rows:
            print(f"{name} {delay:.2f} s into planning: stopped in {stop:.3f} s, exit {code}")
        worst = max(r[2] for r in rows)
        print(f"stop time: max {worst:.3f} s, median {sorted(r[2] for r in rows)[len(rows) // 2]:.3f}"
              f" s over {len(rows)} trials (load average {os.getloadavg()[0]:.1f})")
        return 0 if all(r[3] in (130, 143) for r in rows) and worst < 2.0 else 1
    cases = corpus(args.cases, args.seed)
    memory = int(args.memory_gib * 2**30)
    t0 = time.perf_counter()
    rows = []
    with ThreadPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(run_case, c, work, args.time_limit, memory, args.command)
                   for c in cases]
        for i, fut in enumerate(futures):
            rows.append(fut.result())
            r = rows[-1]
            print(f"[{i + 1}/{len(cases)}] {r['name']}: exit {r['code']} {r['status']} "
                  f"{r['seconds']:.1f} s {r['rss_mib']:.0f} MiB {' '.join(r['problems'])}",
                  flush=True)
    counts = collections.Counter((r["code"], r["status"]) for r in rows)
    print(f"\n{len(rows)} cases in {time.perf_counter() - t0:.0f} s (load average "
          f"{os.getloadavg()[0]:.1f}); time limit {args.time_limit:g} s, memory cap "
          f"{args.memory_gib:g} GiB")
    print("outcome                      cases")
    for (code, status), n in sorted(counts.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        label = f"exit {code}" + (f" ({status})" if status else "")
        print(f"  {label:<27}{n:5d}")
    for r in sorted(rows, key=lambda r: -r["seconds"])[:3]:
        print(f"slow: {r['name']} {r['seconds']:.1f} s (exit {r['code']} {r['status']})")
    top = max(rows, key=lambda r: r["rss_mib"])
    print(f"peak memory: {top['rss_mib']:.0f} MiB RSS ({top['name']}, exit {top['code']})")
    bad = [r for r in rows if r["problems"]]
    for r in bad:
        print(f"BROKEN {r['name']}: {', '.join(r['problems'])}: {r['stderr']}")
    print(f"{len(bad)} cases broke the contract")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
