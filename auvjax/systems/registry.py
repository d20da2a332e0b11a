"""Controllers and plants by name: the shipped ones, or ``"module:attribute"`` import paths to the
user's own, and the System that simulates a pair.

An import path may name a :class:`~auvjax.systems.base.Controller` or a plain function
``control(y, model, *, gain=default, ...) -> Inputs`` (its keyword defaults are its gains); a plant
path a :class:`~auvjax.systems.base.Plant` or a function ``plant(s, F, vehicle, current, *,
param=default, ...) -> State``. A module is looked up first in the folders given (next to the spec
that names it; for a command's ``--controller``, next to its ``--spec``, then the working
directory), then on ``sys.path``. Everything is checked before any compute: a name that is not
shipped, a module that does not import, an attribute that is missing or of the wrong kind, and a
law that fails on the paper's case all raise :class:`~auvjax.systems.schema.InvalidInput` with one line.
"""

from __future__ import annotations

import importlib
import inspect
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from . import ilos, references, yang_li
from .actuated import REMUS100, Actuated, ActuatedPlant, Actuators, commands_actuators
from .base import Controller, Model, Plant, System, stateless
from .errorsystem import ErrorKernel
from .generic import FOSSEN, TwelveState
from .references import Reference, TimeReference
from .schema import InvalidInput

#: Controllers that ship with auvjax, by the name specs use.
CONTROLLERS: dict[str, Controller] = {c.name: c for c in (yang_li.CONTROLLER, ilos.CONTROLLER)}
#: Plants that ship with auvjax.
PLANTS: dict[str, Plant | ActuatedPlant] = {FOSSEN.name: FOSSEN, REMUS100.name: REMUS100}
#: Kernels: "auto" takes the fast error-coordinate kernel where one exists (the paper's law on the
#: paper's plant), "generic" always the 12-state System.
KERNELS = ("auto", "generic")
#: Modules imported from a user's file, by name (the Dask executor ships them to its workers).
USER_MODULES: set[str] = set()
_RESOLVED: dict[tuple[str, str, str], Any] = {}
#: Where import paths are looked up before ``sys.path``: a folder, several in order, or none.
Folders = str | Path | Sequence[str | Path] | None


def folders(base_dir: Folders) -> tuple[Path, ...]:
    """``base_dir`` as a tuple of folders, in lookup order (duplicates dropped)."""
    if base_dir is None:
        return ()
    given = [base_dir] if isinstance(base_dir, str | Path) else list(base_dir)
    return tuple(dict.fromkeys(Path(d) for d in given if d))


def _import(path: str, what: str, base_dir: Folders) -> Any:
    if path.count(":") != 1 or not all(path.split(":")):
        raise InvalidInput(f"{what} {path!r} is not an import path; write 'module:attribute'")
    module_name, attr = path.split(":")
    dirs = folders(base_dir)
    added = [str(d) for d in dirs if str(d) not in sys.path]
    sys.path[:0] = added
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        where = "".join(f"{d}, then " for d in dirs)
        raise InvalidInput(
            f"{what} {path!r}: no module {exc.name!r} (looked in {where}on sys.path)"
        ) from None
    except Exception as exc:  # a user's module may fail to import in any way
        msg = str(exc).splitlines()[0] if str(exc) else ""
        raise InvalidInput(
            f"{what} {path!r}: importing {module_name} failed: {type(exc).__name__}: {msg}"
        ) from None
    finally:
        for d in added:
            sys.path.remove(d)
    if not hasattr(module, attr):
        raise InvalidInput(f"{what} {path!r}: module {module_name} has no attribute {attr!r}")
    top = module_name.split(".")[0]
    if top not in ("auvjax", "jax", "numpy"):
        USER_MODULES.add(top)
    return getattr(module, attr)


def _resolve(kind: str, name: str, base_dir: Folders, shipped: dict, cls: type, from_function, check):
    """A shipped object by name, or the object an import path names (made from a function if it
    is one), checked once and cached so that every resolution returns the same (jit-static) object."""
    if not isinstance(name, str) or not name:
        raise InvalidInput(f"{kind} must be a name or an import path string, got {name!r}")
    if name in shipped:
        return shipped[name]
    if ":" not in name:
        import difflib

        lower = {k.lower(): k for k in shipped}  # (REMUS100 and remus100 alike)
        close = [lower[c] for c in difflib.get_close_matches(name.lower(), list(lower), n=1)]
        known = f"shipped: {', '.join(shipped)}, or an import path 'module:function' to your own"
        if close:
            raise InvalidInput(f"unknown {kind} {name!r}; did you mean {close[0]}? ({known})")
        raise InvalidInput(f"unknown {kind} {name!r}; {known}")
    key = (kind, name, str(folders(base_dir)))
    if key not in _RESOLVED:
        obj = _import(name, kind, base_dir)
        if isinstance(obj, cls):
            made = obj
        elif callable(obj):
            made = from_function(obj, name)
        else:
            raise InvalidInput(
                f"{kind} {name!r} must be a {cls.__name__} or a function, got {type(obj).__name__}"
            )
        check(made)
        _RESOLVED[key] = made
    return _RESOLVED[key]


def resolve_controller(name: str, base_dir: Folders = None) -> Controller:
    """The controller a spec names: a shipped name or ``"module:attribute"``, its module looked up
    in ``base_dir`` (a folder, or several in order) first, then on ``sys.path``."""

    def check(c: Controller) -> None:
        _check_gains(c, name)
        _dry_run(TwelveState(c), name)

    return _resolve(
        "controller", name, base_dir, CONTROLLERS, Controller, lambda f, n: stateless(f, n), check
    )


def resolve_reference(
    name: str, points=None, base_dir: Folders = None, turn_radius: float | None = None
) -> Reference | TimeReference | None:
    """The reference a spec names: ``"circle"`` (None: the paper's), a shipped path (waypoints
    through ``points``, their corners' default radius ``turn_radius``), or ``"module:function"``, a
    user's function of time (:func:`references.from_function`)."""
    if ":" not in name:
        return references.resolve(name, points, turn_radius)
    if points is not None or turn_radius is not None:
        raise InvalidInput(f"a [path] table is for reference 'waypoints', not {name!r}", "reference")
    shipped = {}
    return _resolve(
        "reference", name, base_dir, shipped, TimeReference, references.from_function, references.dry_run
    )


def resolve_plant(name: str, base_dir: Folders = None) -> Plant | ActuatedPlant:
    """The plant a spec names: a shipped name or ``"module:attribute"``."""

    def check(p: Plant) -> None:
        _dry_run(TwelveState(yang_li.CONTROLLER, p), name)

    return _resolve("plant", name, base_dir, PLANTS, Plant, _plant_from_function, check)


def _plant_from_function(fn, name: str) -> Plant:
    params = list(inspect.signature(fn).parameters.values())
    if len(params) < 4:
        raise InvalidInput(
            f"plant {name!r} must be a function (s, F, vehicle, current, *, param=default, ...)"
        )
    extra = []
    for p in params[4:]:
        if isinstance(p.default, bool) or not isinstance(p.default, int | float):
            raise InvalidInput(f"plant {name!r}: parameter {p.name!r} needs a numeric default")
        extra.append((p.name, float(p.default)))
    return Plant(name, fn, tuple(extra), (inspect.getdoc(fn) or "").split("\n")[0])


def _check_gains(c: Controller, name: str) -> None:
    from .inputs import COMMON

    for gain in c.gain_names:
        if not gain.isidentifier() or gain in COMMON or gain == "controller":
            raise InvalidInput(
                f"controller {name!r}: gain {gain!r} clashes with an input of the loop; rename it"
            )


def _dry_run(system: System, name: str) -> None:
    """Trace the right-hand side once on the paper's case, so a broken law is refused before any
    compute rather than failing inside a compiled sweep."""
    import jax
    import numpy as np

    try:
        x0, k = system.prepare({}, 0.01, np)
        if isinstance(system, TwelveState):
            law = system.controller.law

            def first(x, k_):
                return law(x[0], Model(k_.vehicle, k_.estimate), k_.gains, x[1])

            out = jax.eval_shape(first, x0, k)
            F = out[0] if isinstance(out, tuple) and len(out) == 2 else out
            if isinstance(F, Actuators):  # (for a plant with actuators: checked by system())
                return
            if not (hasattr(F, "F_u") and hasattr(F, "F_r")):
                raise InvalidInput(
                    f"{name!r} must return Inputs(F_u, F_r) (or, on a plant with actuators, "
                    f"Actuators), got {type(F).__name__}"
                )
        jax.eval_shape(lambda x, k_: system.rhs(x, k_), x0, k)
        jax.eval_shape(lambda x, k_: system.observe(x, k_), x0, k)
    except InvalidInput:
        raise
    except Exception as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise InvalidInput(f"{name!r} fails on the paper's case: {type(exc).__name__}: {msg}") from None


def system(
    c: Controller,
    plant_: Plant | ActuatedPlant = FOSSEN,
    kernel: str = "auto",
    reference: Reference | None = None,
) -> System:
    """The System that simulates ``c`` on ``plant_``: the fast kernel for the paper's law on the
    paper's plant (unless ``kernel = "generic"``), :class:`Actuated` for a plant with its own
    state and actuators, else :class:`TwelveState`; along ``reference`` (a path; None: the
    paper's circle), refused for a controller that cannot follow one."""
    if kernel not in KERNELS:
        raise InvalidInput(f"kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")
    if reference is not None and "path" not in c.follows:
        why = " (it divides by r_d, which is 0 on a straight leg)" if c is yang_li.CONTROLLER else ""
        raise InvalidInput(
            f"controller {c.name!r} cannot follow a {reference.name}{why}: it follows "
            f"{', '.join(c.follows)} only; use ilos, or a controller that declares follows = ('path',)",
            "reference",
        )
    if isinstance(plant_, ActuatedPlant):
        return Actuated(c, plant_, reference=reference)
    if reference is not None:
        return TwelveState(c, plant_, reference=reference)
    if kernel == "auto" and c is yang_li.CONTROLLER and plant_ is FOSSEN:
        return ErrorKernel()
    if c not in CONTROLLERS.values() and commands_actuators(c):
        six = ", ".join(n for n, p in PLANTS.items() if isinstance(p, ActuatedPlant))
        raise InvalidInput(
            f"controller {c.name!r} commands actuators (it returns Actuators): it needs a plant that "
            f"has them ({six}), not {plant_.name}"
        )
    return TwelveState(c, plant_)


def paper() -> System:
    """The paper's loop, on the fast kernel."""
    return ErrorKernel()


def source_hash(path: str, base_dir: Folders = None) -> str:
    """A hash of the source file an import path's module comes from (so a resumed sweep notices
    an edited controller); empty when it has none."""
    import hashlib

    module = sys.modules.get(path.split(":")[0])
    if module is None:
        _import(path, "import path", base_dir)
        module = sys.modules[path.split(":")[0]]
    try:
        return hashlib.sha256(Path(inspect.getfile(module)).read_bytes()).hexdigest()[:16]
    except (TypeError, OSError):
        return ""
