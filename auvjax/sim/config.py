"""What a run is asked to do: the horizon (how long, how finely, the tail window), the precision,
the metrics' tolerances, and the limits every run's settings are held to.

A :class:`Horizon` is the one description of time in auvjax: the engine's :class:`SimConfig` holds
one, and so does every study's configuration; each study states its own default horizon once
(:mod:`auvjax.studies.horizon`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..systems.schema import InvalidInput
from .integrate import n_steps_for

DTYPES = {"float32": jnp.float32, "float64": jnp.float64}
#: Steps per case beyond which a person's run is refused (hours for one trajectory; checked where
#: a spec or a command's settings are read, :func:`auvjax.studies.budget.check_steps`).
MAX_STEPS_PER_CASE = 100_000_000
#: Steps per case beyond which every run is refused (:meth:`Horizon.validate`): the accuracy guard
#: re-runs its sample of a run that passed :data:`MAX_STEPS_PER_CASE` at a half and a quarter of
#: its step, which must not be refused after the run's cases are computed.
HARD_MAX_STEPS = 4 * MAX_STEPS_PER_CASE
#: A tail window left unset covers this much of the horizon's end at most [s]: a period
#: ``2 pi / r_d`` of the paper's circle (15.7 s at ``r_d = 0.4``).
DEFAULT_TAIL = 16.0


def _number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)


@dataclass(frozen=True)
class Horizon:
    """How long a case runs, its RK4 step, and the window at its end that tail metrics look at.

    Args:
        t_final: horizon [s], > 0.
        dt: the step [s] asked for; the step used lands on ``t_final`` (:attr:`steps`).
        tail: the window [s] of the tail metrics and of ``success``, in ``[0, t_final]``; None:
            :data:`DEFAULT_TAIL`, shortened to ``t_final`` when the horizon is shorter.
    """

    t_final: float = 36.0
    dt: float = 0.01
    tail: float | None = None

    def __post_init__(self):
        if self.tail is None and _number(self.t_final):
            object.__setattr__(self, "tail", min(DEFAULT_TAIL, float(self.t_final)))

    def validate(self, dtype: str = "float64") -> None:
        """Raises :class:`~auvjax.systems.schema.InvalidInput` naming the first setting out of range
        (``{t_final}``, ``{dt}``, ``{tail}``)."""
        for name in ("t_final", "dt"):
            value = getattr(self, name)
            if not (_number(value) and value > 0):
                raise InvalidInput(f"{{{name}}} must be a positive finite number, got {value!r}", name)
        if self.dt > self.t_final:
            raise InvalidInput(
                f"{{dt}} ({self.dt}) must not exceed {{t_final}} ({self.t_final})", "dt", names=("t_final",)
            )
        tiny = np.finfo(DTYPES.get(dtype, jnp.float64)).tiny
        if self.dt < tiny:
            raise InvalidInput(
                f"{{dt}} must be at least {tiny:.3g} s, the smallest {dtype} step, got {self.dt!r}", "dt"
            )
        if not self.t_final / self.dt <= HARD_MAX_STEPS:
            raise InvalidInput(
                f"{{t_final}} / {{dt}} = {self.t_final:g} s / {self.dt:g} s is {self.t_final / self.dt:.3g} "
                f"steps per case, more than {HARD_MAX_STEPS:,} (hours for one trajectory); raise {{dt}} or "
                "shorten {t_final}",
                "dt",
                names=("t_final",),
            )
        if not (_number(self.tail) and 0 <= self.tail <= self.t_final):
            raise InvalidInput(
                f"{{tail}} must be in [0, t_final = {self.t_final}], got {self.tail!r}", "tail"
            )

    @property
    def steps(self) -> tuple[int, float, int]:
        """``(n_steps, dt_used, n_tail)``: the step lands on ``t_final``; the tail in whole steps."""
        n, dt = n_steps_for(self.t_final, self.dt)
        return n, dt, min(n, round(self.tail / dt))

    def replace(self, **changes) -> Horizon:
        return dataclasses.replace(self, **changes)


class Timed:
    """A configuration that holds a :class:`Horizon` as ``horizon``: ``t_final``, ``dt``, ``tail``
    and ``steps`` read through to it, and its dict form is flat (the horizon's fields beside the
    others: :meth:`to_dict`, :meth:`from_dict`)."""

    horizon: Horizon

    @property
    def t_final(self) -> float:
        return self.horizon.t_final

    @property
    def dt(self) -> float:
        return self.horizon.dt

    @property
    def tail(self) -> float:
        return self.horizon.tail

    @property
    def steps(self) -> tuple[int, float, int]:
        """``(n_steps, dt_used, n_tail)`` of the horizon."""
        return self.horizon.steps

    def to_dict(self) -> dict:
        """Every setting in one flat dict (:meth:`from_dict` rebuilds it)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        h = d.pop("horizon")
        return {**dataclasses.asdict(h), **{k: _plain(v) for k, v in d.items()}}

    @classmethod
    def from_dict(cls, d: dict):
        d = dict(d)
        h = {k: d.pop(k) for k in ("t_final", "dt", "tail") if k in d}
        return cls(horizon=Horizon(**h), **d)


def _plain(v):
    return dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v


def timed(cls):
    """A :class:`Timed` dataclass whose constructor also takes the horizon's fields:
    ``CheckConfig(t_final=60.0)`` is ``CheckConfig(horizon=<its default>.replace(t_final=60.0))``
    (its tail shortened to fit a shorter horizon unless given), and a field given beside
    ``horizon`` overrides it (so ``dataclasses.replace(cfg, dt=0.05)`` changes the step)."""
    default = next(f.default for f in dataclasses.fields(cls) if f.name == "horizon")
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    init = cls.__init__

    def __init__(self, *args, t_final=None, dt=None, tail=None, **kwargs):
        given = {k: v for k, v in (("t_final", t_final), ("dt", dt), ("tail", tail)) if v is not None}
        if given:
            kwargs.update(zip(names, args, strict=False))  # (positional fields, by name)
            args = ()
            base = kwargs.get("horizon") or default
            if "t_final" in given and tail is None and _number(t_final) and _number(base.tail):
                given["tail"] = min(base.tail, t_final)
            kwargs["horizon"] = base.replace(**given)
        init(self, *args, **kwargs)

    __init__.__doc__ = init.__doc__
    cls.__init__ = __init__
    return cls


@timed
@dataclass(frozen=True)
class SimConfig(Timed):
    """Per-run settings of the engine: the horizon, the dtype, the settling tolerance [m] and the
    divergence bound on the error norm, and the seed of the stochastic stressors.

    Given as ``SimConfig(horizon=Horizon(...), ...)`` or with the horizon's fields
    (``SimConfig(t_final=60.0, dt=0.02)``; a field given overrides ``horizon``'s). The defaults
    are a sweep spec's: 36 s at 0.01 s with a 16 s tail (shortened to fit a shorter horizon),
    float32.
    """

    horizon: Horizon = Horizon()
    dtype: str = "float32"
    settle_tol: float = 0.1
    diverge: float = 1e3
    seed: int = 0

    def replace(self, **changes) -> SimConfig:
        """This configuration with some settings changed (the horizon's fields included)."""
        return dataclasses.replace(self, **changes)

    def validate(self) -> None:
        """Raises :class:`~auvjax.systems.schema.InvalidInput` naming the first setting out of range."""
        if not isinstance(self.horizon, Horizon):
            raise InvalidInput(f"{{horizon}} must be a Horizon, got {self.horizon!r}", "horizon")
        for name in ("settle_tol", "diverge"):
            value = getattr(self, name)
            if not (_number(value) and value > 0):
                raise InvalidInput(f"{{{name}}} must be a positive finite number, got {value!r}", name)
        if not isinstance(self.dtype, str) or self.dtype not in DTYPES:
            raise InvalidInput(f"{{dtype}} must be one of {', '.join(DTYPES)}, got {self.dtype!r}", "dtype")
        self.horizon.validate(self.dtype)


def precision(dtype: str):
    """A context in which ``dtype`` computes: float64 turns on JAX's 64-bit mode for its duration
    only (importing auvjax changes no global setting)."""
    if dtype == "float64" and not jax.config.jax_enable_x64:
        return jax.enable_x64(True)
    return contextlib.nullcontext()
