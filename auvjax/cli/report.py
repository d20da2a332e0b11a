"""``auvjax report``: one sweep's output as a self-contained HTML page."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..systems.schema import InvalidInput

NAME = "report"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="one sweep's output as a self-contained HTML page",
        description="Turn the output folder of `auvjax sweep` into one HTML file with the figures, "
        "spec, metadata, accuracy guard and the worst cases with their trajectories.",
    )
    p.add_argument("dir", help="a sweep's output folder (with metadata.json and results.parquet)")
    p.add_argument("--output", help="the HTML file (default: DIR/report.html)")
    return p


def run(args: argparse.Namespace) -> int:
    from ..viz import report

    if args.output is not None:  # a file in a folder that can be written, checked before the page is built
        target = Path(args.output)
        if target.is_dir():
            raise InvalidInput(f"--output {target} is a folder; name the page's file: {target}/report.html")
        args.session.made(target.parent)  # (removed again if DIR turns out to hold no sweep)
    if Path(args.dir).is_dir():  # not while a sweep is writing it
        args.session.lock(args.dir)
    path = report.write(args.dir, args.output)
    print(f"wrote {path}")
    return 0
