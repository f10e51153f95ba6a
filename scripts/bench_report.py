#!/usr/bin/env python
"""Size and write time of OUT/report.html on the shipped scenes (issue #19 budget: <= 6 MB,
written in <= 1.5 s on the paper scenes).

    python scripts/bench_report.py [--repeats 3] [SCENARIO ...]

Each scene is solved once (no figures, no report) into a temporary directory; then, in a
fresh interpreter each time, ``vsplan report OUT`` is timed as a whole (imports included) and
``report.write_report`` alone (what `vsplan solve` prints as its report stage). Prints one row
per scene (median over the repeats) and the load average, which matters on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STAGE = ("import sys, time; t0 = time.perf_counter(); from vsplan.report import write_report; "
         "t1 = time.perf_counter(); write_report(sys.argv[1]); "
         "print(time.perf_counter() - t1, t1 - t0)")


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", help="scenario files (default: scenarios/*.yaml)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    files = args.scenarios or sorted(str(p) for p in (ROOT / "scenarios").glob("*.yaml"))
    print(f"load average before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} "
          f"{os.getloadavg()[2]:.2f}")
    print(f"{'scene':<34}{'status':>18}{'steps':>7}{'size MB':>9}{'write s':>9}"
          f"{'command s':>11}{'load':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        for f in files:
            out = Path(tmp) / Path(f).stem
            subprocess.run([sys.executable, "-m", "vsplan", "solve", f, "-o", str(out),
                            "--no-figures", "--no-report"], env=_env(), capture_output=True,
                           timeout=900)
            if not (out / "result.json").is_file():
                print(f"{Path(f).stem:<34}{'no result.json':>18}")
                continue
            import json

            js = json.loads((out / "result.json").read_text())
            steps = (js.get("tracking") or {}).get("steps", 0)
            writes, commands = [], []
            for _ in range(args.repeats):
                r = subprocess.run([sys.executable, "-c", STAGE, str(out)], env=_env(),
                                   capture_output=True, text=True, timeout=300, check=True)
                writes.append(float(r.stdout.split()[0]))
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "vsplan", "report", str(out)], env=_env(),
                               capture_output=True, timeout=300, check=True)
                commands.append(time.perf_counter() - t0)
            size = (out / "report.html").stat().st_size / 1e6
            print(f"{Path(f).stem:<34}{js['status']:>18}{steps:>7}{size:>9.2f}"
                  f"{statistics.median(writes):>9.2f}{statistics.median(commands):>11.2f}"
                  f"{os.getloadavg()[0]:>6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
