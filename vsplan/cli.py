"""The `vsplan` command line. Exit codes: 0 success, 1 job failed, 2 invalid input.

Each command is one subparser block in ``build_parser`` and one ``_cmd_<name>(args) -> int``
handler. ``main`` never lets a traceback out: invalid input (a ScenarioError, a usage error)
exits 2 with one line on stderr, anything unexpected exits 1 with one line (``--traceback``
shows the traceback for debugging).
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import re
import sys
import traceback
from contextlib import nullcontext
from pathlib import Path

from . import FIGURE_FORMATS, __version__
from .limits import (MAX_BLUR_PX, MAX_CAMPAIGN_RUNS, MAX_GREY_NOISE, MAX_PX, MAX_SUPERSAMPLE,
                     MAX_TIME_S, WORKERS_PER_CORE, max_workers)

EXIT_OK, EXIT_FAILED, EXIT_INPUT = 0, 1, 2


def _error(message: str) -> None:
    print(message, file=sys.stderr)


DEFAULT_TIME_LIMIT_S = 600.0
_MAX_SEED = 2**63 - 1


def _seed_arg(text: str) -> int:
    """argparse type of a seed: an integer in [0, 2^63 - 1]."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 0 <= value <= _MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be in [0, 2^63 - 1], got {text}")
    return value


def _number_arg(minimum: float, inclusive: bool = True, maximum: float | None = None):
    """argparse type of a finite number >= minimum (> minimum when not inclusive), <= maximum."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        ok = value >= minimum if inclusive else value > minimum
        if maximum is not None:
            ok = ok and value <= maximum
        if not (math.isfinite(value) and ok):
            raise argparse.ArgumentTypeError(
                f"must be a finite number {'>=' if inclusive else '>'} {minimum:g}"
                + (f" and <= {maximum:g}" if maximum is not None else "") + f", got {text}")
        return value
    return parse


def _int_arg(minimum: int, maximum: int):
    """argparse type of an integer in [minimum, maximum]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"must be in [{minimum}, {maximum}], got {text}")
        return value
    return parse


def _path_arg(text: str) -> str:
    """argparse type of a file or directory name: not empty ('' would mean the current
    directory, or ./out/<name> for -o, without saying so) and not too long for the system."""
    if not text:
        raise argparse.ArgumentTypeError("must be a file or directory name, got ''")
    try:
        os.stat(text)
    except OSError as exc:  # a missing file is for the command to report
        if exc.errno == errno.ENAMETOOLONG:
            raise argparse.ArgumentTypeError(
                f"the name is too long for the file system ({len(text)} characters)") from None
    return text


def _scenario_files(paths: list[str]) -> list[str]:
    """Files named on the command line; a directory stands for its *.yaml and *.yml files."""
    out = []
    for p in paths:
        path = Path(p)
        if path.is_dir():
            found = sorted([*path.glob("*.yaml"), *path.glob("*.yml")])
            out += [str(f) for f in found] or [p]  # an empty directory is reported as a failure
        else:
            out.append(p)
    return out


# --- vsplan validate ---------------------------------------------------------------------------

def _cmd_validate(args) -> int:
    from .scenario import ScenarioError, load_scenario

    status = EXIT_OK
    for path in _scenario_files(args.files):
        if Path(path).is_dir():
            _error(f"FAIL {path}: no *.yaml or *.yml files in this directory")
            status = EXIT_INPUT
            continue
        try:
            s = load_scenario(path)
        except ScenarioError as exc:
            _error(f"FAIL {path}: {exc}")
            status = EXIT_INPUT
            continue
        if not args.quiet:
            print(f"OK {s.name}: {s.summary()}")
        if args.verbose:
            _print_tightest(s)
    return status


def _print_tightest(s) -> None:
    """The smallest margin of each kind at each end pose, against its requirement."""
    from .scenario import end_pose_margins

    tightest: dict = {}
    for m in end_pose_margins(s):
        key = (m.pose, m.kind)
        if key not in tightest or m.value - m.required < tightest[key].value - tightest[key].required:
            tightest[key] = m
    for (pose, kind), m in tightest.items():
        print(f"  {pose:8s} {kind:10s} {m.value:10.4g} {m.unit:6s} (needs >= {m.required:g}) "
              f"{m.path}")


# --- vsplan schema -----------------------------------------------------------------------------

def _cmd_schema(args) -> int:
    from .scenario import json_schema, reference_markdown, write_text_atomic

    text = reference_markdown() if args.markdown else json.dumps(json_schema(), indent=2) + "\n"
    if args.output in (None, "-"):
        sys.stdout.write(text)
        return EXIT_OK
    try:
        write_text_atomic(args.output, text)
    except OSError as exc:
        _error(f"vsplan schema: cannot write {args.output}: {exc.strerror or exc}")
        return EXIT_INPUT
    return EXIT_OK


# --- vsplan init -------------------------------------------------------------------------------

def _cmd_init(args) -> int:
    from .scenario import ScenarioError, load_yaml, scenario_from_dict, starter_yaml, write_text_atomic

    text = starter_yaml(args.name)
    try:  # the name is checked as the file will be (empty, a line break)
        scenario_from_dict(load_yaml(text))
    except ScenarioError as exc:
        _error(f"vsplan init: NAME: {exc.problem}")
        return EXIT_INPUT
    if args.output == "-":
        sys.stdout.write(text)
        return EXIT_OK
    out = Path(args.output or re.sub(r"[^\w.-]+", "_", args.name).strip("._") + ".yaml")
    if out.exists() and not args.force:
        _error(f"vsplan init: {out} exists (use --force to overwrite)")
        return EXIT_INPUT
    try:
        write_text_atomic(out, text)
    except OSError as exc:
        _error(f"vsplan init: cannot write {out}: {exc.strerror or exc}")
        return EXIT_INPUT
    print(f"wrote {out} (check it with: vsplan validate {out})")
    return EXIT_OK


# --- vsplan estimate ---------------------------------------------------------------------------

def _cmd_estimate(args) -> int:
    from .estimation import estimate_relative_pose
    from .scenario import load_scenario

    from .stopping import TimeLimitReached, time_limit

    s = load_scenario(args.file, images=args.images)
    views = None
    try:
        with time_limit(args.time_limit):
            if s.images is None:
                est = estimate_relative_pose(s, args.seed, method=args.method,
                                             measurement=args.measurement,
                                             accept_px=args.accept_px, intrinsics=args.intrinsics)
            else:
                from .from_images import estimate_from_images, measure_images

                views = measure_images(s, accept_px=args.accept_px)
                est = estimate_from_images(s, views, method=args.method,
                                           accept_px=args.accept_px, intrinsics=args.intrinsics)
    except TimeLimitReached as exc:
        _error(f"vsplan estimate: timeout: {exc}")
        return EXIT_FAILED
    if args.json:
        from .results import plain  # NaN / inf (e.g. an unobservable K's std) become null

        print(json.dumps(plain({**est.to_dict(), "detections": views and {
            k: v.to_dict() for k, v in views.items()}}), indent=2, allow_nan=False))
    else:
        print(f"{s.name}: {est.summary(s.units)}")
    return EXIT_OK if est.converged else EXIT_FAILED


# --- vsplan render (issue #14) --------------------------------------------------------------------

def _cmd_render(args) -> int:
    from .detect import DetectionError, require_image_libraries
    from .scenario import load_scenario

    try:
        require_image_libraries()
    except DetectionError as exc:
        _error(f"vsplan render: {exc}")
        return EXIT_FAILED
    from .render import RenderOptions, render_pair

    s = load_scenario(args.file)
    if not s.has_truth:
        _error(f"{args.file}: poses: required to render the images")
        return EXIT_INPUT
    from .limits import MAX_RENDER_PIXELS, MAX_RENDER_RAYS

    if s.camera.width * s.camera.height > MAX_RENDER_PIXELS:
        _error(f"{args.file}: camera.image_size: {s.camera.width}x{s.camera.height} is more "
               f"than {MAX_RENDER_PIXELS} pixels (a documented limit)")
        return EXIT_INPUT
    rays = s.camera.width * s.camera.height * args.supersample**2
    if rays > MAX_RENDER_RAYS:
        _error(f"vsplan render: --supersample {args.supersample} on a {s.camera.width}x"
               f"{s.camera.height} image casts up to {rays:.3g} rays (limit {MAX_RENDER_RAYS:.3g})"
               ": lower --supersample")
        return EXIT_INPUT
    out = Path(args.output)
    try:
        out.mkdir(parents=True, exist_ok=True)
        paths = render_pair(s, out, s.seed if args.seed is None else args.seed,
                            RenderOptions(supersample=args.supersample, blur_px=args.blur,
                                          noise_grey=args.noise), jitter=not args.no_jitter)
    except OSError as exc:
        _error(f"vsplan render: cannot write the images to {out}: {exc}")
        return EXIT_INPUT
    print(f"wrote {paths[0]} and {paths[1]} (try: vsplan solve {args.file} --images "
          f"{paths[0]} {paths[1]})")
    return EXIT_OK


# --- vsplan solve / vsplan plan (issue #6) ------------------------------------------------------

def _progress(line: str) -> None:
    """A progress line on stdout; when its reader has gone (a pipe to `head`), the job goes
    on with stdout sent to /dev/null (it used to end as 'cannot write the results to OUT')."""
    try:
        print(line)
    except BrokenPipeError:
        _detach_stdout()


def _job(args, stop_after: str) -> int:
    """Shared by solve and plan: load, make OUT, run the pipeline, print, exit 0/1/2."""
    from .pipeline import default_out_dir, solve, validate
    from .results import discard_stage, open_stage

    loaded = validate(args.file, images=args.images)  # read once; a ScenarioError exits 2 in main
    out = Path(args.output) if args.output else default_out_dir(loaded[0].name)
    try:  # before any work: an output directory that cannot be written is invalid input
        discard_stage(open_stage(out))
    except OSError as exc:
        _error(f"vsplan {args.command}: cannot write to the output directory {out}: {exc}")
        return EXIT_INPUT
    figures = None if stop_after != "baseline" or args.no_figures else args.figures
    try:
        result = solve(loaded, out, seed=args.seed, progress=_progress, stop_after=stop_after,
                       figures=figures, animate=stop_after == "baseline" and args.animate,
                       report=stop_after == "baseline" and not args.no_report,
                       time_limit=args.time_limit)
    except OSError as exc:
        _error(f"vsplan {args.command}: cannot write the results to {out}: {exc}")
        return EXIT_FAILED
    return result


def _cmd_solve(args) -> int:
    from .results import summary_table

    result = _job(args, "baseline")
    if isinstance(result, int):
        return result
    print()
    print(summary_table(result))
    if not result.is_success():
        _error(f"vsplan solve: {result.status}: {result.reason}")
        return EXIT_FAILED
    return EXIT_OK


def _cmd_plan(args) -> int:
    result = _job(args, "plan")
    if isinstance(result, int):
        return result
    plan = result.plan
    if plan is not None:
        d = plan.dense_check
        print(f"plan: {plan.status} ({plan.solver}: {plan.solver_status}, {plan.iterations} "
              f"iterations, build {plan.build_time_s:.2f} s, solve {plan.solve_time_s:.2f} s, "
              f"objective {plan.objective:.4g}, degree "
              f"{plan.to_dict()['degree']}, N = {plan.collocation})")
        if d is not None:
            print(f"dense check: {d.samples} samples, worst {d.worst_constraint} "
                  f"{d.worst_margin:+.3g} at w = {d.worst_w:.3f}"
                  + (" (satisfied)" if d.satisfied else " (VIOLATED)"))
        print("min margins: " + ", ".join(f"{k} {v:.3g}" for k, v in plan.min_margin.items()))
    if not result.is_success():
        _error(f"vsplan plan: {result.status}: {result.reason}")
        return EXIT_FAILED
    return EXIT_OK


# --- vsplan plot (issue #7) ----------------------------------------------------------------------

def _cmd_plot(args) -> int:
    from .plots import OutputsError, load_outputs, write_figures

    try:
        outputs = load_outputs(args.out)
    except OutputsError as exc:
        _error(f"vsplan plot: {exc}")
        return EXIT_INPUT
    try:
        paths = write_figures(args.out, args.figures, args.animate, outputs=outputs)
    except OSError as exc:
        _error(f"vsplan plot: cannot write the figures to {Path(args.out) / 'figures'}: "
               f"{exc.strerror or exc}")
        return EXIT_FAILED
    print(f"{Path(args.out) / 'figures'}/: {', '.join(p.name for p in paths)}")
    return EXIT_OK


def _cmd_report(args) -> int:
    from .plots import OutputsError
    from .report import ReportError, write_report

    try:
        path = write_report(args.out)
    except OutputsError as exc:
        _error(f"vsplan report: {exc}")
        return EXIT_INPUT
    except (ReportError, OSError) as exc:
        _error(f"vsplan report: cannot write {Path(args.out) / 'report.html'}: "
               f"{getattr(exc, 'strerror', None) or exc}")
        return EXIT_FAILED
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return EXIT_OK


def _add_job_options(p) -> None:
    p.add_argument("--seed", type=_seed_arg, default=None,
                   help="noise seed (default: the scenario's)")
    p.add_argument("--time-limit", type=_number_arg(0.0, inclusive=False, maximum=MAX_TIME_S),
                   default=DEFAULT_TIME_LIMIT_S, metavar="S",
                   help="wall-clock limit in seconds of the estimation, planning and tracking "
                   f"(default {DEFAULT_TIME_LIMIT_S:g}); when it runs out the job ends with "
                   "status timeout (recorded in result.json) and exit 1")


def _add_figure_options(p, solve: bool) -> None:
    fig = p.add_mutually_exclusive_group() if solve else p
    fig.add_argument("--figures", choices=FIGURE_FORMATS, default="png", metavar="FMT",
                     help="figure format: png (default), pdf or svg")
    if solve:
        fig.add_argument("--no-figures", action="store_true",
                         help="write no figures (those of an earlier run in OUT are removed)")
    p.add_argument("--animate", action="store_true",
                   help="also write the camera view over time as GIF (and MP4 when ffmpeg is "
                   "available): figures/animation.gif, figures/animation_baseline.gif")


_IMAGES_EXIT = (" With images: 1 also when an entity is not found, two blobs claim its colour "
                "or a cut sphere leaves too little outline; 2 for a missing, unreadable or "
                "wrong-size image (nothing is written either way).")


def _add_images_option(p) -> None:
    p.add_argument("--images", nargs=2, metavar=("INITIAL", "DESIRED"), default=None,
                   type=_path_arg,
                   help="camera images (PNG) at F° and F*: the features are detected in them "
                   "(instead of the scenario's images or simulation); poses become optional")


# --- vsplan generate / vsplan campaign (issue #9) -----------------------------------------------

def _cmd_generate(args) -> int:
    from .generate import generate_data, generated_yaml, write_generated

    try:
        data = generate_data(args.spheres, args.points, args.obstacles, args.seed,
                             calibration_pct=args.calibration_pct, noise_std_px=args.noise,
                             rotation_deg=tuple(args.rotation_deg))
    except ValueError as exc:
        _error(f"vsplan generate: {exc}")
        return EXIT_INPUT
    if args.output == "-":
        sys.stdout.write(generated_yaml(data, comments=not args.no_comments))
        return EXIT_OK
    try:
        write_generated(data, args.output, comments=not args.no_comments)
    except OSError as exc:
        _error(f"vsplan generate: cannot write {args.output}: {exc.strerror or exc}")
        return EXIT_INPUT
    print(f"wrote {args.output}: {data['name']}")
    return EXIT_OK


def _cmd_campaign(args) -> int:
    from .campaign import (
        PIPELINE_RUN, CampaignError, load_campaign, parse_dask, resolve, run_campaign, with_runs,
    )

    try:
        c = load_campaign(args.spec)
        if args.runs is not None:
            c = with_runs(c, args.runs)
        if args.dask:
            parse_dask(args.dask)
    except (CampaignError, ValueError) as exc:
        _error(f"vsplan campaign: {exc}")
        return EXIT_INPUT
    try:
        if args.run_fn:
            resolve(args.run_fn)
    except Exception as exc:  # noqa: BLE001 - importing the user's module may raise anything
        _error(f"vsplan campaign: --run {args.run_fn}: {type(exc).__name__}: {exc}")
        return EXIT_INPUT
    out = Path(args.output) if args.output else Path("out") / "campaigns" / re.sub(
        r"[^\w.-]+", "_", c.name).strip("._")
    try:  # before any run: an output directory that cannot be written is invalid input
        import tempfile

        out.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=out).close()
    except OSError as exc:
        _error(f"vsplan campaign: cannot write to the output directory {out}: "
               f"{exc.strerror or exc}")
        return EXIT_INPUT
    try:
        res = run_campaign(c, out, workers=args.workers, dask=args.dask, resume=args.resume,
                           timeout=args.timeout, run_fn=args.run_fn or PIPELINE_RUN)
    except CampaignError as exc:
        _error(f"vsplan campaign: {exc}")
        return EXIT_INPUT
    except OSError as exc:
        _error(f"vsplan campaign: cannot write the results to {out}: {exc.strerror or exc} "
               f"(the runs recorded so far are in {out}/runs.csv)")
        return EXIT_FAILED
    except KeyboardInterrupt:
        _error(f"vsplan campaign: interrupted; the finished runs are in {out}/runs.csv "
               f"(continue with: vsplan campaign {args.spec} -o {out} --resume)")
        return 130
    overall = res.summary["overall"]
    print(f"{c.name}: {res.recorded}/{res.total} runs recorded ({res.ran} now) in {out}/")
    for name, st in [("overall", overall), *res.summary["scenes"].items()]:
        s, v = st["success"], st["violations"]
        rate = f"{100 * s['rate']:.1f} %" if s["rate"] is not None else "-"
        lo, hi = (s["ci95"] or [float("nan")] * 2)
        vs = v["vsplan"]["rate"]
        bs = v["baseline"]["rate"]
        print(f"  {name}: success {rate} [{100 * lo:.1f}, {100 * hi:.1f}] of {s['n']} runs; "
              f"runs with a violation: vsplan "
              f"{'-' if vs is None else f'{100 * vs:.1f} %'} of {v['vsplan']['n']}, baseline "
              f"{'-' if bs is None else f'{100 * bs:.1f} %'} of {v['baseline']['n']}")
    return EXIT_OK if res.complete else EXIT_FAILED


# --- the parser --------------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    """argparse with a usage error on one line (exit 2), as every other input error."""

    def error(self, message: str):
        self.exit(EXIT_INPUT, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="vsplan",
        description="Visual-servoing path planning for targets made of spheres and points.",
        epilog="Exit codes: 0 success, 1 the job failed (infeasible, solver or tracking "
        "failure), 2 invalid input (usage, YAML, schema, geometry), 130 / 143 stopped by "
        "Ctrl-C / SIGTERM.",
    )
    parser.add_argument("--version", action="version", version=f"vsplan {__version__}")
    parser.add_argument("--traceback", action="store_true",
                        help="show the Python traceback of an unexpected error (for bug reports)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    # vsplan validate
    p = sub.add_parser(
        "validate", help="check scenario files without running anything",
        description="Check scenario files (structure, then the geometry at both end poses: "
        "target in the image with both K, clearance, occlusion, rank). One line per file: "
        "'OK name: ...' on stdout or 'FAIL file: field.path: problem' on stderr.",
        epilog="Exit codes: 0 all files valid, 2 at least one invalid.",
    )
    p.add_argument("files", nargs="+", metavar="FILE", type=_path_arg,
                   help="scenario YAML file, or a directory of them")
    p.add_argument("-q", "--quiet", action="store_true", help="print failures only")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="also print the tightest margin of each kind at each end pose")
    p.set_defaults(run=_cmd_validate)

    # vsplan schema
    p = sub.add_parser(
        "schema", help="print the JSON Schema of scenario files",
        description="Print the JSON Schema (draft 2020-12) of the scenario format, for editor "
        "completion and checking (e.g. '# yaml-language-server: $schema=scenario.schema.json'). "
        "It covers the structure; geometry is checked by 'vsplan validate'.",
        epilog="Exit codes: 0 written, 2 cannot write FILE.",
    )
    p.add_argument("-o", "--output", metavar="FILE", type=_path_arg,
                   help="write to FILE instead of stdout")
    p.add_argument("--markdown", action="store_true",
                   help="print the reference table of every key (Markdown) instead")
    p.set_defaults(run=_cmd_schema)

    # vsplan init
    p = sub.add_parser(
        "init", help="write a commented starter scenario",
        description="Write a starter scenario that validates, with every key and its meaning "
        "as a comment; edit it from there.",
        epilog="Exit codes: 0 written, 2 an unusable NAME, FILE exists (without --force) or "
        "cannot be written.",
    )
    p.add_argument("name", metavar="NAME", help="scenario name")
    p.add_argument("-o", "--output", metavar="FILE", type=_path_arg,
                   help="output file ('-' for stdout; default NAME.yaml)")
    p.add_argument("-f", "--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(run=_cmd_init)

    # vsplan estimate
    p = sub.add_parser(
        "estimate", help="estimate the pose of F* in F° from the two simulated images",
        description="Simulate the images at F° and F* (true K, noise), then estimate the pose "
        "of F* in F° by virtual visual servoing (paper §3.1), and print it with its errors "
        "against the scenario's true poses.",
        epilog="Exit codes: 0 converged, 1 not converged (local minimum, ambiguous, "
        "iteration limit), 2 invalid input." + _IMAGES_EXIT,
    )
    p.add_argument("file", metavar="FILE", type=_path_arg, help="scenario YAML file")
    _add_job_options(p)
    p.add_argument("--method", choices=("se3", "rotvec", "rotvec_printed"), default=None,
                   help="pose update (default: the scenario's estimation.method)")
    p.add_argument("--measurement", choices=("analytic", "rendered"), default=None,
                   help="measurement model (default: the scenario's estimation.measurement)")
    p.add_argument("--accept-px", type=_number_arg(0.0, inclusive=False, maximum=MAX_PX),
                   default=None,
                   metavar="PX",
                   help="largest residual (px) accepted at a least-squares minimum "
                   "(default 3 clip_px + 2)")
    p.add_argument("--intrinsics", choices=("fixed", "refine"), default=None,
                   help="trust K_estimated, or estimate fx, fy, cx, cy with both poses "
                   "(default: the scenario's estimation.intrinsics)")
    p.add_argument("--json", action="store_true", help="print the result.json section instead")
    _add_images_option(p)
    p.set_defaults(run=_cmd_estimate)

    # vsplan solve
    p = sub.add_parser(
        "solve", help="the whole job: estimate, plan, track, baseline, write the results",
        description="Validate the scenario, estimate F* in F° from the simulated images, plan "
        "the camera path, follow it with closed-loop IBVS (true K, noise), run plain IBVS as "
        "the baseline, and write OUT/result.json, plan.csv, tracking.csv and baseline.csv "
        "(each atomically), the figures in OUT/figures/ and the interactive OUT/report.html. "
        "One progress line per stage, then "
        "a summary table.",
        epilog="Exit codes: 0 success, 1 the job failed (estimation, infeasible plan, solver "
        "or tracking failure; the reason is printed and recorded in result.json), 2 invalid "
        "input." + _IMAGES_EXIT,
    )
    p.add_argument("file", metavar="FILE", type=_path_arg, help="scenario YAML file")
    p.add_argument("-o", "--output", metavar="OUT", type=_path_arg,
                   help="output directory (default: ./out/<scenario name>)")
    _add_job_options(p)
    _add_figure_options(p, solve=True)
    p.add_argument("--no-report", action="store_true",
                   help="write no OUT/report.html (an earlier one in OUT is removed)")
    _add_images_option(p)
    p.set_defaults(run=_cmd_solve)

    # vsplan render
    p = sub.add_parser(
        "render", help="draw the camera images at F° and F* as PNG (for the images path)",
        description="Ray cast the target as the true camera sees it at F° and F*: shaded "
        "coloured spheres (Lambertian), point markers (size_px), a grey textured background, "
        "anti-aliasing by supersampling, optional blur and sensor noise; each entity's image "
        "is moved by the scenario's camera noise unless --no-jitter. Writes DIR/initial.png "
        "and DIR/desired.png (atomically).",
        epilog="Exit codes: 0 written, 1 the images extra is missing, 2 invalid input or "
        "cannot write DIR.",
    )
    p.add_argument("file", metavar="FILE", type=_path_arg, help="scenario YAML file (with poses)")
    p.add_argument("-o", "--output", metavar="DIR", required=True, type=_path_arg,
                   help="output directory")
    p.add_argument("--seed", type=_seed_arg, default=None, help="seed (default: the scenario's)")
    p.add_argument("--supersample", type=_int_arg(1, MAX_SUPERSAMPLE), default=4, metavar="S",
                   help=f"S x S rays per pixel, 1 <= S <= {MAX_SUPERSAMPLE} (default 4)")
    p.add_argument("--blur", type=_number_arg(0.0, maximum=MAX_BLUR_PX), default=0.0,
                   metavar="PX", help=f"Gaussian blur sigma in px, <= {MAX_BLUR_PX:g} (default 0)")
    p.add_argument("--noise", type=_number_arg(0.0, maximum=MAX_GREY_NOISE), default=2.0,
                   metavar="GREY", help="sensor noise std in grey levels of 255, <= "
                   f"{MAX_GREY_NOISE:g} (default 2)")
    p.add_argument("--no-jitter", action="store_true",
                   help="do not move the entities by the scenario's camera noise")
    p.set_defaults(run=_cmd_render)

    # vsplan plot
    p = sub.add_parser(
        "plot", help="redraw the figures of a solved scenario from its saved outputs",
        description="Draw OUT/figures/ from OUT/result.json, plan.csv, tracking.csv and "
        "baseline.csv alone (nothing is solved again): the 3-D scene, the camera views at F° "
        "and F*, the planned, executed and baseline image trajectories, the margins along w "
        "and t, feature errors and velocities.",
        epilog="Exit codes: 0 written, 1 cannot write, 2 OUT lacks the saved outputs.",
    )
    p.add_argument("out", metavar="OUT", type=_path_arg, help="output directory of 'vsplan solve'")
    _add_figure_options(p, solve=False)
    p.set_defaults(run=_cmd_plot)

    # vsplan report
    p = sub.add_parser(
        "report", help="write the interactive OUT/report.html from the saved outputs",
        description="Write OUT/report.html from OUT/result.json, plan.csv, tracking.csv and "
        "baseline.csv alone: one offline HTML file (plotly.js embedded, no network request) "
        "with the 3-D scene to turn around, a time slider moving the camera along the "
        "executed path with its image, the margins along w and t, and the summary. Needs "
        "plotly: pip install 'vsplan[report]'.",
        epilog="Exit codes: 0 written, 1 cannot write (or plotly missing), 2 OUT lacks the "
        "saved outputs.",
    )
    p.add_argument("out", metavar="OUT", type=_path_arg, help="output directory of 'vsplan solve'")
    p.set_defaults(run=_cmd_report)

    # vsplan plan
    p = sub.add_parser(
        "plan", help="estimate and plan only; write plan.csv and result.json",
        description="Estimate F* in F° from the simulated images and plan the camera path; "
        "print a compact report and write OUT/plan.csv and OUT/result.json (tracking and "
        "baseline left empty).",
        epilog="Exit codes: 0 a plan was found and verified, 1 estimation or planning "
        "failed, 2 invalid input." + _IMAGES_EXIT,
    )
    p.add_argument("file", metavar="FILE", type=_path_arg, help="scenario YAML file")
    p.add_argument("-o", "--output", metavar="OUT", type=_path_arg,
                   help="output directory (default: ./out/<scenario name>)")
    _add_job_options(p)
    _add_images_option(p)
    p.set_defaults(run=_cmd_plan)

    # vsplan generate
    p = sub.add_parser(
        "generate", help="write a random valid scenario (reproducible from --seed)",
        description="Write a random scenario that validates: a target of spheres and points "
        "seen with margin from both poses (both K), an initial pose rotated by 20-70 deg "
        "(--rotation-deg) "
        "looking at the target, and obstacles across the straight path between the two "
        "camera centres (both end poses clear). The same arguments write the same file.",
        epilog="Exit codes: 0 written, 2 impossible request (the reason is printed).",
    )
    p.add_argument("--spheres", type=int, default=3, metavar="N", help="target spheres (default 3)")
    p.add_argument("--points", type=int, default=0, metavar="M", help="target points (default 0)")
    p.add_argument("--obstacles", type=int, default=1, metavar="K", help="obstacles (default 1)")
    p.add_argument("--seed", type=_seed_arg, default=0, metavar="S",
                   help="random seed (default 0)")
    p.add_argument("--calibration-pct", type=_number_arg(0.0), default=2.0, metavar="P",
                   help="K_estimated off by up to P %% per intrinsic (default 2)")
    p.add_argument("--noise", type=_number_arg(0.0, maximum=MAX_PX), default=0.5, metavar="PX",
                   help="image noise std in px (default 0.5)")
    p.add_argument("--rotation-deg", type=_number_arg(0.0, maximum=180.0), nargs=2,
                   default=[20.0, 70.0],
                   metavar=("LO", "HI"), help="range of the initial pose's rotation from the "
                   "desired one, 0 <= LO <= HI <= 180 (default 20 70)")
    p.add_argument("-o", "--output", metavar="FILE", required=True, type=_path_arg,
                   help="output scenario file ('-' for stdout)")
    p.add_argument("--no-comments", action="store_true", help="omit the per-key comments")
    p.set_defaults(run=_cmd_generate)

    # vsplan campaign
    p = sub.add_parser(
        "campaign", help="run many perturbed scenarios and summarise the outcome",
        description="Run a campaign spec (scenes x runs, each run's perturbation drawn from "
        "the campaign seed and its index) on local worker processes or a Dask cluster; "
        "append OUT/runs.csv as runs finish, then write OUT/summary.json and OUT/figures/. "
        "A run that raises, hangs past the timeout or kills its worker is recorded with its "
        "reason and the campaign goes on.",
        epilog="Exit codes: 0 every run recorded, 1 incomplete, 130 interrupted (continue with "
        "--resume), 2 invalid spec, "
        "options or output directory, or a --dask scheduler that cannot be reached.",
    )
    p.add_argument("spec", metavar="SPEC", type=_path_arg, help="campaign YAML file")
    p.add_argument("-o", "--output", metavar="OUT", type=_path_arg,
                   help="output directory (default: ./out/campaigns/<campaign name>)")
    p.add_argument("--workers", type=_int_arg(1, max_workers()), default=None, metavar="N",
                   help=f"local worker processes, <= {max_workers()} ({WORKERS_PER_CORE} per core; "
                   "default: all cores)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run on Dask: tcp://HOST:PORT of a scheduler, or local:N for a "
                   "LocalCluster of N workers on 127.0.0.1")
    p.add_argument("--runs", type=_int_arg(1, MAX_CAMPAIGN_RUNS), default=None, metavar="N",
                   help="N runs of every scene instead of the spec's (a quick first look; "
                   "--resume must then give the same N)")
    p.add_argument("--resume", action="store_true",
                   help="continue the campaign in OUT, skipping the runs already recorded")
    p.add_argument("--timeout", type=_number_arg(0.0, inclusive=False, maximum=MAX_TIME_S),
                   default=None, metavar="S",
                   help="per-run time limit in seconds (default: the spec's timeout_s)")
    p.add_argument("--run", metavar="MODULE:FUNCTION", default=None, dest="run_fn",
                   help="run function (scenario, seed) -> dict row, importable by the workers "
                   "(default: the whole pipeline, vsplan.campaign:pipeline_run)")
    p.set_defaults(run=_cmd_campaign)

    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on usage errors, 0 on --help/--version
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help()
        return EXIT_INPUT
    from .detect import DetectionError, ImageFileError
    from .scenario import ScenarioError
    from .stopping import Interrupted, reraise, stop_guard

    try:
        # campaign stops its workers itself on KeyboardInterrupt
        guard = nullcontext() if args.command == "campaign" else stop_guard()
        with guard, np_quiet():
            try:
                code = args.run(args)
            except Exception:
                # a stop that C code turned into another error (SystemError: DM.__array__
                # returned a result with an exception set) is the stop, not a bug
                reraise()
                raise
            sys.stdout.flush()  # a full disk or a closed pipe shows here, not at exit
        return code
    except ScenarioError as exc:
        _error(f"{exc.source + ': ' if exc.source else ''}{exc}")
        return EXIT_INPUT
    except DetectionError as exc:  # an unusable image is input (2); an entity not found, 1
        _error(f"vsplan {args.command}: {exc}")
        return EXIT_INPUT if isinstance(exc, ImageFileError) else EXIT_FAILED
    except (KeyboardInterrupt, Interrupted) as exc:
        what = exc if isinstance(exc, Interrupted) else "interrupted"
        note = ("; the outputs in OUT are whole (the earlier run's, or this one's)"
                if args.command in ("solve", "plan", "plot") else "")
        _error(f"vsplan {args.command}: {what}{note}")
        return getattr(exc, "exit_code", 130)
    except BrokenPipeError:
        _detach_stdout()
        return EXIT_OK
    except OSError as exc:
        if exc.errno is not None and getattr(exc, "filename", None) is None:
            _detach_stdout()  # writing stdout failed (e.g. > /dev/full)
            _error(f"vsplan {args.command}: cannot write the output: {exc.strerror}")
            return EXIT_FAILED
        return _internal_error(args, exc)
    except Exception as exc:  # never a bare traceback for users (docs/design.md §5)
        return _internal_error(args, exc)


FAST_EXIT_COMMANDS = ("solve", "plan")  # they start no process and leave no thread behind


def run() -> None:
    """The `vsplan` executable: main(), then the exit. After solve and plan (every file
    written, synced and moved into OUT, the staging directory removed) the interpreter's
    teardown, which frees numpy's and CasADi's objects one by one (~50 ms, more under load),
    is skipped: stdout and stderr are flushed and the process ends with os._exit. The other
    commands exit normally (a campaign's worker pools, for one, are shut down at exit), and so
    does every command under a profiler or tracer (`python -m cProfile -m vsplan`, coverage),
    which writes its results at exit."""
    argv = sys.argv[1:]
    code = main(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    watched = sys.getprofile() is not None or sys.gettrace() is not None
    if command in FAST_EXIT_COMMANDS and not watched:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)
    sys.exit(code)


def _internal_error(args, exc: BaseException) -> int:
    if args.traceback:
        traceback.print_exception(exc)
    _error(f"vsplan {args.command}: internal error: {type(exc).__name__}: {exc} "
           "(rerun with --traceback and report it)")
    return EXIT_FAILED


def np_quiet():
    """numpy floating-point warnings off: non-finite numbers are checked where they arise."""
    import numpy as np

    return np.errstate(all="ignore")


def _detach_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush cannot fail again."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    run()
