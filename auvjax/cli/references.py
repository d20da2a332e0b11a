"""``auvjax references``: the shipped references (the paper's circle and the paths), their inputs
and which controllers follow them."""

from __future__ import annotations

import argparse

NAME = "references"


def add_parser(sub) -> argparse.ArgumentParser:
    return sub.add_parser(NAME, help="list the shipped references (circle, line, lawnmower, waypoints)")


def run(args: argparse.Namespace) -> int:
    from ..systems import references, registry

    for name, doc in references.DOCS.items():
        print(f"{name}: {doc}")
        ref = references.REFERENCES[name] or (
            references.waypoints([(0, 0), (1, 0)]) if name != "circle" else None
        )
        if ref is None:
            print("    inputs: x_d0, y_d0, psi_d0, u_d, v_d0, r_d (r_d > 0: the paper's law divides by it)")
        else:
            extra = ", ".join(
                f"{s.name}"
                + ("" if s.default is None else f"={s.default:g}")
                + (f" [{s.unit}]" if s.unit else "")
                for s in ref.all_inputs
            )
            print(f"    inputs: x_d0, y_d0, psi_d0 (its start and first heading), u_d (its speed), {extra}")
            if name == "waypoints":
                print(
                    "    points: [path] points = [[x, y], ...] in the spec "
                    "(relative to x_d0, y_d0, rotated by psi_d0)"
                )
        kind = "circle" if ref is None else "path"
        who = [c.name for c in registry.CONTROLLERS.values() if kind in c.follows]
        print(f"    followed by: {', '.join(who)}")
    print('your own: reference = "module:function", a function (t, *, param=default, ...) returning')
    print("    (x_d, y_d, psi_d, u_d, v_d, r_d) (its parameters are inputs; no mission targets)")
    print(
        'choose one with [system] reference = "..." in a spec, or compare them on identical cases with '
        '[grid] reference = { values = ["line", "lawnmower"] }'
    )
    print('a controller declares follows = ("circle", "path")')
    return 0
