"""What the commands share: the parser class, the flags several commands take (defined once), the
vehicle, reference and gains a study runs with, and the session a command runs in (its output
folders and their locks)."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..systems.params import Vehicle
from ..systems.schema import InputSpec, InvalidInput


class Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing usage, so every error is one line, and reads a
    negative number in scientific notation (``-1e-3``) as a value, not a flag, as Python 3.13's
    argparse does (3.11's takes only ``-1`` and ``-0.5``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str):
        command = self.prog.removeprefix("auvjax").strip()
        raise InvalidInput(f"auvjax: error: {command + ': ' if command else ''}{message}")


# --- the session: what a running command holds ----------------------------------------------------


@dataclass
class Session:
    """What one command holds until it ends: the locks on its output folders, and the folders it
    created (removed again if the command is refused and they hold nothing but its lock).
    ``one_shot``: the process runs this command, then exits (:func:`auvjax.cli.entry`)."""

    one_shot: bool = False
    held: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)
    created: list[Path] = field(default_factory=list)

    def out(self, path: str | Path) -> Path:
        """The command's output folder: created, checked writable, and locked until the command
        ends (a second writer into it is refused, naming this one)."""
        out = self.made(path)
        self.lock(out)
        return out

    def lock(self, folder: str | Path) -> None:
        """Hold the writer's lock on ``folder`` until the command ends."""
        from ..sim.store import FolderLock

        self.held.enter_context(FolderLock(folder))

    def made(self, path: str | Path) -> Path:
        """:func:`~auvjax.sim.store.output_folder`, remembered when it is new."""
        from ..sim.store import output_folder

        new = not Path(path).exists()
        out = output_folder(path)
        if new:
            self.created.append(out)
        return out

    def remove_unused(self) -> None:
        """Remove the folders this command created, where it wrote nothing but its lock."""
        for folder in self.created:
            with contextlib.suppress(OSError):
                if {p.name for p in folder.iterdir()} <= {".auvjax.lock"}:
                    (folder / ".auvjax.lock").unlink(missing_ok=True)
                    folder.rmdir()

    def freeze_imports(self) -> None:
        """In a one-command process, keep Python's cyclic garbage collector from walking what is
        imported so far again: those objects live until the process exits (a first sweep's full
        collections otherwise hold the GIL while its kernel compiles). Not when :func:`main` is
        called from Python: objects frozen there are never collected, and a caller may run many
        commands."""
        if self.one_shot:
            import gc

            gc.freeze()


def warn(message: str, spell=None) -> None:
    """A warning on stderr, ``auvjax: warning: ...``, its parameters written as ``spell`` writes
    them (the command's flags)."""
    import sys

    from ..systems.schema import worded

    text = worded(message, spell)
    text = text[len("warning: ") :] if text.startswith("warning: ") else text
    print(f"auvjax: warning: {text}", file=sys.stderr)


# --- flags several commands take -------------------------------------------------------------------

#: Library parameters whose flag is not ``--`` + the name with dashes.
FLAG_OF = {"r_d": "--rd", "u_d": "--ud"}


def flag_spelling(parser: argparse.ArgumentParser):
    """``spell(name) -> flag or None``: how a command's parser writes a library parameter (its
    flag, where it has one), for :meth:`~auvjax.systems.schema.InvalidInput.named`."""
    flags = {s for a in parser._actions for s in a.option_strings}

    def spell(name: str) -> str | None:
        flag = FLAG_OF.get(name, "--" + name.replace("_", "-"))
        return flag if flag in flags else None

    return spell


def add_out(p: argparse.ArgumentParser, default: str) -> None:
    """``--out``: the output folder; ``default`` a path, or how the command names one (with <>)."""
    fixed = "<" not in default
    help = f"output folder (default: {'%(default)s' if fixed else default})"
    p.add_argument("--out", default=default if fixed else None, help=help)


def add_devices(p: argparse.ArgumentParser, what: str = "devices") -> None:
    p.add_argument("--devices", type=int, help=f"{what} (CPU: host devices; default: one per core)")


def add_seed(p: argparse.ArgumentParser, help: str | None = None) -> None:
    p.add_argument("--seed", type=int, default=0, help=help or "seed of every draw (default: %(default)s)")


def add_vehicle_flags(p: argparse.ArgumentParser, gains: bool = False, rd: bool = False) -> None:
    """``--m11 ... --d33 --ud [--rd] --spec`` and, with ``gains``, ``--k1 ... --k4``."""
    g = p.add_argument_group("vehicle and reference (default: the paper's, or --spec's [base])")
    for name, default in Vehicle()._asdict().items():
        g.add_argument(f"--{name}", type=float, default=None, help=f"(paper: {default:g})")
    g.add_argument("--ud", type=float, default=None, help="reference surge speed u_d [m/s] (paper: 5)")
    if rd:
        g.add_argument("--rd", type=float, default=None, help="reference yaw rate r_d [rad/s] (paper: 0.4)")
    g.add_argument(
        "--spec",
        help="read the vehicle, u_d (and r_d, gains where the command takes them) from a sweep spec's [base]",
    )
    if gains:
        k = p.add_argument_group("gains (default: the paper's; k2 tied to k1 m11/m22 by (10))")
        for name in ("k1", "k2", "k3", "k4"):
            k.add_argument(f"--{name}", type=float, default=None)


def check_shared(args: argparse.Namespace) -> None:
    """Flags several subcommands take, checked in one place before anything runs."""
    from ..systems.schema import seed

    if getattr(args, "seed", None) is not None:
        seed("--seed", args.seed)
    for flag in ("out", "output"):
        path = getattr(args, flag, None)
        if path == "":
            raise InvalidInput(f"--{flag} must name a path, got an empty one")
        if path is not None and any(ord(c) < 32 or ord(c) == 127 for c in str(path)):
            raise InvalidInput(f"--{flag} must not hold control characters (a newline, a tab): {str(path)!r}")
    if getattr(args, "max_cases", 1) < 1:
        raise InvalidInput(f"--max-cases must be >= 1, got {args.max_cases}")


# --- the vehicle, reference and gains a study runs with -------------------------------------------


def spec_base(args: argparse.Namespace) -> dict:
    """``--spec``'s ``[base]`` (empty without one)."""
    if not getattr(args, "spec", None):
        return {}
    from ..studies import spec as spec_mod

    return dict(spec_mod.load(args.spec).base)


def six_dof_plant(args: argparse.Namespace):
    """The plant with its own state and actuators that ``--spec`` runs (REMUS 100), or None."""
    if not getattr(args, "spec", None):
        return None
    from ..studies import spec as spec_mod
    from ..systems import registry
    from ..systems.actuated import ActuatedPlant

    plants = [registry.PLANTS.get(p) for p in spec_mod.load(args.spec).system.plants]
    return next((p for p in plants if isinstance(p, ActuatedPlant)), None)


def design_model_only(args: argparse.Namespace, command: str) -> None:
    """Refuse a ``--spec`` whose plant has its own state and actuators (REMUS 100): ``command``
    reasons about the 3-DOF design model only (Theorem 1's), in one line that says what to run."""
    if not getattr(args, "spec", None):
        return
    six = [p.name for p in [six_dof_plant(args)] if p is not None]
    if six:
        raise InvalidInput(
            f"{args.spec}: auvjax {command} speaks for the 3-DOF design model (Theorem 1's), not for "
            f"the plant {six[0]}; give the design model instead (its m11 ... d33 are in the sweep's "
            "metadata.json or `auvjax plants`), and run check, falsify, estimate or tune on the vehicle"
        )


def study_inputs(
    args: argparse.Namespace, keys=("k1", "k2", "k3", "k4", "r_d"), theory: str | None = None
) -> tuple[dict, dict]:
    """``(vehicle and u_d, gains and r_d)`` from the flags, then ``--spec``'s ``[base]``, then the
    paper's; checked against the inputs' ranges. ``theory``: the command, when it speaks for the
    design model only (a 6-DOF plant in ``--spec`` is refused)."""
    from ..systems.inputs import COMMON

    if theory:
        design_model_only(args, theory)
    base = spec_base(args)
    vehicle = {}
    for name in (*Vehicle._fields, "u_d"):
        flag = getattr(args, "ud" if name == "u_d" else name, None)
        value = flag if flag is not None else base.get(name)
        if value is not None:
            vehicle[name] = float(value)
    COMMON.validate(vehicle)
    rest = {}
    for name in keys:
        flag = getattr(args, "rd" if name == "r_d" else name, None)
        value = flag if flag is not None else base.get(name)
        if value is not None:
            finite(f"--{'rd' if name == 'r_d' else name}", value)
            rest[name] = float(value)
    plant = None if theory else six_dof_plant(args)
    if plant is not None:  # the design model is the plant's own reduction, where not given
        from ..systems.actuated import design_vehicle

        defaults = dict(plant.defaults)
        vehicle.setdefault("u_d", float(base.get("u_d", defaults["u_d"])))
        r_d = float(rest.get("r_d", base.get("r_d", defaults["r_d"])))
        veh = design_vehicle(vehicle["u_d"], r_d, plant.params)
        for n in Vehicle._fields:
            vehicle.setdefault(n, float(getattr(veh, n)))
    return vehicle, rest


def finite(flag: str, value: float) -> None:
    """A gain or reference rate given by a flag: finite, and within the inputs' bounds
    (:meth:`~auvjax.systems.schema.InputSpec.check`, the one rule for every input)."""
    if not math.isfinite(value):
        raise InvalidInput(f"{flag} must be a finite number, got {value}")
    InputSpec(flag, None, "real").check(value)


def positive(name: str, value: float, unit: str = "") -> None:
    if not (math.isfinite(value) and value > 0):
        raise InvalidInput(f"{name} must be a finite number > 0{unit}, got {value}")
    InputSpec(name, None, "positive", unit.strip()).check(value)  # (the inputs' bounds)


def gains_of(vehicle: dict, given: dict):
    """The gains of laws (3), (4): given ones, the paper's otherwise, k2 tied for this vehicle."""
    from ..studies.scenarios import vehicle_of
    from ..systems.params import Gains

    v = vehicle_of(vehicle)
    tied = Gains.tied(k1=given.get("k1", 1.0), k3=given.get("k3", 3.0), k4=given.get("k4", 2.0), vehicle=v)
    if "k2" in given:
        return tied._replace(k2=given["k2"])
    finite("k2 (tied: k1 m11 / m22; give --k2)", float(tied.k2))
    return tied


def system_for(args: argparse.Namespace):
    """The System of ``--controller`` (the paper's law by default, or the spec's); an import path's
    module is looked up next to ``--spec`` when one is given, then in the working directory, then
    on ``sys.path``."""
    from ..systems import registry

    name = getattr(args, "controller", None)
    spec = getattr(args, "spec", None)
    if name is None and spec:
        from ..studies import spec as spec_mod

        s = spec_mod.load(spec)
        if len(s.systems) == 1:
            return next(iter(s.systems.values()))
    if name is None:
        return registry.paper()
    return registry.system(registry.resolve_controller(name, controller_folders(spec)))


def controller_folders(spec: str | None) -> tuple[Path, ...]:
    """Where a ``--controller`` import path's module is looked up before ``sys.path``: next to the
    ``--spec`` file (when one is given), then the working directory."""
    return (*([Path(spec).resolve().parent] if spec else []), Path.cwd())


# --- devices --------------------------------------------------------------------------------------


def configure_devices(n: int | None) -> list:
    """Choose the JAX devices before the backend starts; on a CPU, ``n`` host devices (default:
    one per core) so that every core works."""
    from ..sim.kernels import local_devices

    cores = os.cpu_count() or 1
    if n is not None and n < 1:
        raise InvalidInput(f"--devices must be >= 1, got {n}")
    if n is not None and n > cores:
        raise InvalidInput(
            f"--devices {n} is more than the {cores} cores here: on a CPU each device is a host thread "
            "pool, and more of them than cores only adds overhead (an accelerator's devices are its chips)"
        )
    host_devices(n or cores)
    return local_devices(n)


def host_devices(n: int) -> None:
    """On a CPU, run ``n`` host devices (must precede the backend's start)."""
    import jax

    jax.config.update("jax_num_cpu_devices", n)
