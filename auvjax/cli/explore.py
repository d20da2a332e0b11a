"""``auvjax explore``: one sweep as a self-contained interactive page (click a cell, see its cases)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..systems.schema import InvalidInput
from ._common import configure_devices

NAME = "explore"


def add_parser(sub) -> argparse.ArgumentParser:
    from ..studies.explore import MAX_TRAJECTORIES, PER_CELL, SAVED

    p = sub.add_parser(
        NAME,
        help="one sweep as an interactive HTML page: click a cell, see its cases",
        description="Turn the output folder of `auvjax sweep` into one self-contained interactive HTML "
        "file (Bokeh, inlined; no network): each [[plot]] of its spec; a click on a cell shows the "
        "cell's metric distribution and its worst cases' paths, position errors and inputs, as the "
        f"sweep saved them in DIR/{SAVED} (a folder without them: re-simulated, {MAX_TRAJECTORIES} at most).",
    )
    p.add_argument("dir", help="a sweep's output folder (with metadata.json, spec.toml and its results)")
    p.add_argument("--output", help="the HTML file (default: DIR/explore.html)")
    p.add_argument(
        "--per-cell",
        type=int,
        default=PER_CELL,
        help="worst cases shown per cell and controller/plant, at most those the sweep saved "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--spec",
        help="the spec file the sweep ran (default: DIR/spec.toml; needed when it names a user's "
        "controller, which lives beside the original spec)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from ..studies import explore

    if args.per_cell < 1:
        raise InvalidInput(f"--per-cell must be >= 1, got {args.per_cell}")
    explore._bokeh()  # a missing extra: one line, before anything is read
    if args.output is not None:
        target = Path(args.output)
        if target.is_dir():
            raise InvalidInput(f"--output {target} is a folder; name the page's file: {target}/explore.html")
        args.session.made(target.parent)
    spec, meta, results = explore.load(args.dir, args.spec)
    if Path(args.dir).is_dir():  # not while a sweep is writing it
        args.session.lock(args.dir)
    configure_devices(1)
    data = explore.collect(args.dir, spec, meta, results, args.per_cell)
    if not spec.plots:
        print(
            "auvjax: note: the spec has no [[plot]]: the page has the sweep's names and numbers only "
            "(add a [[plot]] to the spec, or pass --spec SPEC with plots)",
            file=sys.stderr,
        )
    elif data["why"]:
        print(f"auvjax: note: re-simulating the worst cases: {data['why']}", file=sys.stderr)
    target = Path(args.output) if args.output else Path(args.dir) / "explore.html"
    target.write_text(explore.page(spec, meta, data))
    size = target.stat().st_size
    cut = f"; {data['cut']:,} cells without (the page's cap)" if data["cut"] else ""
    print(
        f"wrote {target} ({size / 1e6:.1f} MB): {len(data['plots'])} plots, "
        f"{len(data['trajectories'])} worst cases {data['source']} ({data['per_cell']} per cell, "
        f"{len(data['t'])} instants each{cut})"
    )
    return 0
