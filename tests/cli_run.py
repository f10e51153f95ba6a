"""Helpers of the tests that run the `vsplan` command in-process and edit its saved outputs."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

from vsplan.cli import main

#: what `vsplan plot` and `vsplan report` read from OUT (figures and report.html are made)
DATA_FILES = ("result.json", "plan.csv", "tracking.csv", "baseline.csv")


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of `vsplan ARGV` run in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def copy_data(src: Path, dst: Path) -> Path:
    """dst holding a copy of the DATA_FILES of the output directory src."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in DATA_FILES:
        shutil.copyfile(src / name, dst / name)
    return dst


def moved_data(src: Path, dst: Path) -> Path:
    """copy_data with result.json's scenario file pointing nowhere: what is redrawn from dst
    must come from the saved outputs alone."""
    copy_data(src, dst)
    js = json.loads((dst / "result.json").read_text())
    js["scenario"]["file"] = str(dst.parent / "gone.yaml")
    (dst / "result.json").write_text(json.dumps(js))
    return dst
