"""``auvjax controllers``: the shipped controllers and their gains."""

from __future__ import annotations

import argparse

NAME = "controllers"


def add_parser(sub) -> argparse.ArgumentParser:
    return sub.add_parser(NAME, help="list the shipped controllers and their gains")


def run(args: argparse.Namespace) -> int:
    from ..systems import registry

    for name, c in registry.CONTROLLERS.items():
        gains = ", ".join(f"{g}={'tied' if d is None else f'{d:g}'}" for g, d in c.gains)
        print(f"{name}: {c.doc}\n    gains: {gains}")
    print('your own: controller = "module:function" in a spec\'s [system] (see the README)')
    return 0
