"""The rotation sweep's scenes through another vsplan checkout (e.g. the planner before #16).

`vsplan campaign scenarios/campaigns/rotation_sweep.yaml -o NEW` runs the sweep on this
checkout. The scenes of an older checkout cannot be generated there (its generator has no
rotation range), so this script carries them over, run by run:

  export SPEC NEW/runs.csv SCENES.json [--runs N]
      (this checkout) each run's generated scene as plain data, with its run index
  run SCENES.json OLD.csv [--timeout S]
      (the other checkout on PYTHONPATH, and this directory) the same runs, one at a time in
      that checkout's campaign sandbox: its validation and pipeline, the same pipeline seeds
  table NEW/runs.csv OLD.csv [--figure PNG]
      success rate and median plan-stage time per rotation bin side by side (Markdown)

A scene the other checkout refuses to load counts as a failure of that checkout (status
invalid, its message in the reason column). Plan time is the plan stage's wall time
(result timings plan_s), the same quantity in every checkout.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

RUN_FN = "rotation_sweep_compare:pipeline_row"


def pipeline_row(scenario, seed: int) -> dict:
    """vsplan.campaign.pipeline_run of the checkout on the path, plus plan_time_s (plan stage
    wall time, s), which older checkouts do not record."""
    from vsplan import campaign, pipeline

    got = {}
    solve = pipeline.solve

    def keep(*args, **kwargs):
        got["result"] = r = solve(*args, **kwargs)
        return r

    pipeline.solve = keep  # pipeline_run imports solve at call time
    try:
        row = campaign.pipeline_run(scenario, seed)
    finally:
        pipeline.solve = solve
    row["plan_time_s"] = got["result"].timings.get("plan_s") if "result" in got else None
    return row


def export(spec: str, runs_csv: str, out: str, runs: int | None) -> None:
    from vsplan import campaign
    from vsplan.generate import generate_data

    c = campaign.load_campaign(spec)
    c = campaign.with_runs(c, runs) if runs else c
    by_index = {t["index"]: t for t in campaign.make_tasks(c, campaign.PIPELINE_RUN)}
    _, rows = campaign.read_runs(runs_csv)
    scenes = []
    for r in sorted(rows, key=lambda r: r["index"]):
        g = by_index[r["index"]]["scene"]["generator"]
        _, _, gen_seed = campaign.run_streams(c.seed, r["index"])
        try:
            data = generate_data(g["spheres"], g["points"], g["obstacles"], gen_seed,
                                 calibration_pct=g["calibration_pct"],
                                 noise_std_px=g["noise_std_px"],
                                 rotation_deg=tuple(g["rotation_deg"]))
        except ValueError as exc:
            data = None
            print(f"run {r['index']}: no scene ({exc})", file=sys.stderr)
        scenes.append({"index": r["index"], "run": r["run"], "name": r["scene"],
                       "turn_deg": r["turn_deg"], "data": data})
    Path(out).write_text(json.dumps({"seed": c.seed, "scenes": scenes}), encoding="utf-8")
    print(f"{len(scenes)} scenes -> {out}")


def run(scenes_json: str, out_csv: str, timeout: float) -> None:
    from vsplan import campaign

    spec = json.loads(Path(scenes_json).read_text(encoding="utf-8"))
    tasks = [{"index": s["index"], "run": s["run"], "seed": spec["seed"], "perturbation": {},
              "max_tries": 1, "run_fn": RUN_FN,
              "scene": {"name": s["name"], "data": s["data"], "generator": None, "source": ""}}
             for s in spec["scenes"] if s["data"] is not None]
    columns = campaign.columns_of(campaign.PIPELINE_RUN)
    columns += [] if "plan_time_s" in columns else ["plan_time_s"]
    log = campaign.RunLog(out_csv, columns)
    try:
        for k, row in enumerate(campaign.local_rows(tasks, 1, timeout), 1):
            log.write(row)
            print(f"[{k}/{len(tasks)}] run {row['index']} {row.get('scene')} {row.get('status')} "
                  f"{row.get('elapsed_s', 0):.1f} s", flush=True)
    finally:
        log.close()


def _bins(rows_new, rows_old):
    """[(scene name, [(new row, old row or None) of each run])] in the campaign's order."""
    old = {r["index"]: r for r in rows_old}
    return [(name, [(r, old.get(r["index"])) for r in rows_new if r["scene"] == name])
            for name in dict.fromkeys(r["scene"] for r in rows_new)]


def _rate(rows, key="status") -> tuple[int, int]:
    return sum(r is not None and r.get(key) == "success" for r in rows), len(rows)


def _median(rows, key) -> float:
    v = [float(r[key]) for r in rows if r is not None and isinstance(r.get(key), (int, float))]
    return float(np.median(v)) if v else float("nan")


def table(new_csv: str, old_csv: str, figure: str | None) -> None:
    from vsplan import campaign

    _, new = campaign.read_runs(new_csv)
    _, old = campaign.read_runs(old_csv)
    print("| rotation bin | runs | turn (deg) | success new | success old | plan ok new | "
          "plan ok old | timeouts new | timeouts old | median plan time new (s) | "
          "median plan time old (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    fig_rows = []
    total = np.zeros(3, int)
    for name, pair in _bins(new, old):
        n_rows, o_rows = [p[0] for p in pair], [p[1] for p in pair]
        turns = [float(r["turn_deg"]) for r in n_rows if isinstance(r.get("turn_deg"), (int, float))]
        n = len(n_rows)
        (sn, _), (so, _) = _rate(n_rows), _rate(o_rows)
        (pn, _), (po, _) = _rate(n_rows, "plan_status"), _rate(o_rows, "plan_status")
        tn, to = _median(n_rows, "plan_time_s"), _median(o_rows, "plan_time_s")
        out_n, out_o = (sum(r is not None and r.get("status") == "timeout" for r in rows)
                        for rows in (n_rows, o_rows))
        total += [sn, so, n]
        print(f"| {name} | {n} | {min(turns):.0f}-{max(turns):.0f} | {sn}/{n} | {so}/{n} | "
              f"{pn}/{n} | {po}/{n} | {out_n} | {out_o} | {tn:.2f} | {to:.2f} |")
        fig_rows.append((float(np.mean(turns)), sn / n, so / n, tn, to))
    print(f"| all | {total[2]} | | {total[0]}/{total[2]} | {total[1]}/{total[2]} | | | | | | |")
    print("\nmedian plan time: over the runs that reached the end of the plan stage (a timeout "
          "has none)")
    refused = [r for r in old if r.get("status") == "invalid"]
    if refused:
        print(f"\nold checkout refused {len(refused)} scene(s) at validation, e.g.: "
              f"{refused[0].get('reason')}")
    if figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        x, sn, so, tn, to = (np.array(v) for v in zip(*fig_rows))
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
        a1.plot(x, 100 * sn, "o-", label="this planner")
        a1.plot(x, 100 * so, "s--", label="before #16")
        a1.set_ylabel("pipeline success (%)")
        a1.set_ylim(-5, 105)
        a2.plot(x, tn, "o-", label="this planner")
        a2.plot(x, to, "s--", label="before #16")
        a2.set_ylabel("median plan stage time (s)")
        a2.set_yscale("log")  # the two planners differ by 10-100x from 90 deg on
        for a in (a1, a2):
            a.set_xlabel("rotation, initial to desired pose (deg, mean of the bin)")
            a.grid(alpha=0.3)
            a.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(figure, dpi=80)
        print(f"figure -> {figure}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export")
    e.add_argument("spec")
    e.add_argument("runs_csv")
    e.add_argument("out")
    e.add_argument("--runs", type=int, help="the --runs the campaign was run with")
    r = sub.add_parser("run")
    r.add_argument("scenes")
    r.add_argument("out")
    r.add_argument("--timeout", type=float, default=60.0)
    t = sub.add_parser("table")
    t.add_argument("new")
    t.add_argument("old")
    t.add_argument("--figure")
    a = p.parse_args(argv)
    if a.cmd == "export":
        export(a.spec, a.runs_csv, a.out, a.runs)
    elif a.cmd == "run":
        run(a.scenes, a.out, a.timeout)
    else:
        table(a.new, a.old, a.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
