"""``auvjax plants``: the shipped plants, their states and their inputs."""

from __future__ import annotations

import argparse

NAME = "plants"


def add_parser(sub) -> argparse.ArgumentParser:
    return sub.add_parser(NAME, help="list the shipped plants with their states and inputs")


def run(args: argparse.Namespace) -> int:
    from ..systems import registry
    from ..systems.actuated import DEPTH_INPUTS, ActuatedPlant, design_vehicle
    from ..systems.params import Inputs, State

    for name, p in registry.PLANTS.items():
        print(f"{name}: {p.doc}")
        if isinstance(p, ActuatedPlant):
            acts = ", ".join(f"{n} [{u}]" for n, u in p.commands)
            print(f"    states ({len(p.states)}): {', '.join(p.states)}")
            print(f"    actuators: {acts}")
            print("        from a 3-DOF law's F_u, F_r through the allocation, or the law's own Actuators")
            print(f"    defaults: {', '.join(f'{k}={v:g}' for k, v in p.defaults)}")
            d = dict(p.defaults)
            veh = design_vehicle(d["u_d"], d["r_d"], p.params)
            print(
                f"    design model at u_d={d['u_d']:g}, r_d={d['r_d']:g} (its reduction, unless given): "
                + ", ".join(f"{n}={float(getattr(veh, n)):.4g}" for n in veh._fields)
            )
            print(f"    depth autopilot inputs: {', '.join(s.name for s in DEPTH_INPUTS)}")
        else:
            print(f"    states ({len(State._fields)}): {', '.join(State._fields)}")
            print(f"    inputs: {', '.join(Inputs._fields)}")
            if p.params:
                print(f"    parameters: {', '.join(f'{n}={d:g}' for n, d in p.params)}")
    print('your own: plant = "module:function" in a spec\'s [system] (a 3-DOF plant; see the README)')
    return 0
