"""The inputs of a case: names, defaults, units, allowed values; one validation for every caller.

A *case* is one closed-loop run, described by named inputs (``x0``, ``V_C``, ``k1``, ...). Every
:class:`~auvjax.systems.base.System` publishes a :class:`Schema` of the inputs it takes; sweep
specs, the engine's library entry point and the command line all validate through
:meth:`Schema.validate`, so a value is judged by one rule wherever it comes from.
"""

from __future__ import annotations

import math
import re
import stat
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

#: A parameter named in a message: ``{name}`` (an identifier in braces).
_PARAMETER = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")


def worded(template: str, spell=None) -> str:
    """A message that names parameters as ``{name}`` (a study's warning, an
    :class:`InvalidInput`'s template), each written as ``spell(name)`` (a flag, a spec key; None,
    or no ``spell``: the library's own name)."""
    return _PARAMETER.sub(lambda m: (spell(m.group(1)) if spell else None) or m.group(1), template)


class InvalidInput(ValueError):
    """A value given by a person (flag, config key, file) is outside what the model allows.

    The message names parameters as ``{name}`` (the one at fault is ``key``): ``str`` writes each
    as the library calls it; whoever knows how the person wrote them (the command line: a flag;
    the spec parser: a TOML key) rewrites the message with :meth:`named`.

    Args:
        message: one line; ``{name}`` for each parameter it names.
        key: the parameter at fault, or None.
        names: other parameters the message names (what to set instead, say).
        spelled: how the library writes a parameter where its bare name would not read (a switch:
            ``{"resume": "resume=True"}``).
    """

    def __init__(
        self,
        message: str,
        key: str | None = None,
        *,
        names: tuple[str, ...] = (),
        spelled: dict[str, str] | None = None,
    ):
        self.template = message
        self.key = key
        self.names = tuple(dict.fromkeys((*(() if key is None else (key,)), *names)))
        self.spelled = dict(spelled or {})
        super().__init__(worded(message, self.spelled.get))

    def named(self, spell) -> InvalidInput:
        """The same error worded for a person: each parameter as ``spell(name)`` writes it (a flag,
        a spec key; None keeps the library's spelling)."""
        return InvalidInput(worded(self.template, lambda n: spell(n) or self.spelled.get(n)))


#: Kinds of values an input may take.
KINDS = ("real", "positive", "nonnegative", "limit")
#: The largest magnitude of a finite input, and the smallest positive one (SI units): the model
#: multiplies and divides its inputs (masses, gains, speeds), and beyond these its quantities
#: overflow float64 (the theorem's matrices, the bounds) or float32 (a sweep's states).
MAX_MAGNITUDE = 1e12
MIN_POSITIVE = 1e-12
#: Seeds are unsigned 32-bit integers (the engine's random keys fold them in as such).
SEED_MAX = 2**32 - 1


@dataclass(frozen=True)
class InputSpec:
    """One input: ``kind`` is ``real`` (any finite number), ``positive`` (> 0), ``nonnegative``
    (>= 0) or ``limit`` (> 0, ``inf`` allowed: no limit). ``default`` None means "derived" (the
    system resolves it from other inputs, e.g. ``k2`` tied to ``k1``, or the current estimate
    defaulting to the true current); ``why`` says why the range is what it is."""

    name: str
    default: float | None
    kind: str = "real"
    unit: str = ""
    doc: str = ""
    why: str = ""

    def check(self, value: Any) -> None:
        """Raises :class:`InvalidInput` naming this input when a value is out of its range."""
        named = self.name.isidentifier()  # (a parameter; else a label such as a flag: as it is)
        name = "{" + self.name + "}" if named else self.name

        def refuse(message: str):
            return InvalidInput(message, self.name if named else None)

        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise refuse(f"{name} must be a number, got {value!r}") from None
        finite = np.isfinite(a) | (np.isposinf(a) if self.kind == "limit" else False)
        if not np.all(finite):
            what = "finite (or inf: no limit)" if self.kind == "limit" else "finite"
            raise refuse(f"{name} must be {what}, got a non-finite value")
        why = f" ({self.why})" if self.why else ""
        if self.kind in ("positive", "limit") and np.any(a <= 0):
            raise refuse(f"{name} must be > 0{why}, got min {a.min():.6g}")
        if self.kind == "nonnegative" and np.any(a < 0):
            raise refuse(f"{name} must be >= 0{why}, got min {a.min():.6g}")
        big = np.abs(np.where(np.isfinite(a), a, 0.0))
        if np.any(big > MAX_MAGNITUDE):
            unlimited = "; inf for no limit" if self.kind == "limit" else ""
            raise refuse(
                f"{name} must be at most {MAX_MAGNITUDE:g} in magnitude (beyond, the model's "
                f"quantities overflow{unlimited}), got {a.flat[np.argmax(big)]:.6g}"
            )
        if self.kind in ("positive", "limit") and np.any(a < MIN_POSITIVE):
            reason = "; ".join(filter(None, (self.why, "below, dividing by it overflows")))
            raise refuse(f"{name} must be at least {MIN_POSITIVE:g} ({reason}), got min {a.min():.6g}")


@dataclass(frozen=True)
class Schema:
    """An ordered, immutable set of :class:`InputSpec` (hashable, so a System holding one can be a
    static argument of ``jax.jit``)."""

    specs: tuple[InputSpec, ...]

    def __post_init__(self):
        names = [s.name for s in self.specs]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"duplicate input names {sorted(dup)}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.specs)

    def __contains__(self, name: str) -> bool:
        return name in self.names

    def __getitem__(self, name: str) -> InputSpec:
        for s in self.specs:
            if s.name == name:
                return s
        raise KeyError(name)

    def defaults(self) -> dict[str, float | None]:
        return {s.name: s.default for s in self.specs}

    def default(self, name: str) -> float | None:
        return self[name].default

    def with_specs(self, specs: Iterable[InputSpec]) -> Schema:
        """This schema with ``specs`` added, or replacing those of the same name (in place)."""
        new = {s.name: s for s in specs}
        out = [new.pop(s.name, s) for s in self.specs]
        return Schema((*out, *new.values()))

    def restrict(self, name: str, kind: str, why: str) -> Schema:
        """This schema with one input's allowed range narrowed (e.g. ``r_d`` > 0 for a controller
        that divides by it)."""
        return self.with_specs([replace(self[name], kind=kind, why=why)])

    def validate(self, columns: Mapping[str, Any]) -> None:
        """Refuse unknown names and values out of range, before any compute.

        Raises:
            InvalidInput: one line naming the input and what is allowed.
        """
        for name, value in columns.items():
            if name not in self.names:
                raise InvalidInput(f"unknown input {name!r}; allowed: {', '.join(self.names)}")
            if value is None and self[name].default is None:
                continue  # "derived", as if not given
            self[name].check(value)


#: The largest input file read (a spec, a gains CSV; such files take kilobytes).
MAX_INPUT_BYTES = 64 << 20


def read_text(path: str | Path, what: str) -> str:
    """A person's input file as text (a UTF-8 byte-order mark dropped).

    Raises:
        InvalidInput: ``cannot read {what} {path}: ...``: missing, not a regular file (a folder, a
            device such as /dev/zero, a FIFO), larger than :data:`MAX_INPUT_BYTES`, or not UTF-8
            text.
    """
    p = Path(path)
    where = f"cannot read {what} {p}"
    try:
        if not stat.S_ISREG(p.stat().st_mode):
            raise InvalidInput(f"{where}: not a regular file")
        with p.open("rb") as f:
            data = f.read(MAX_INPUT_BYTES + 1)
    except OSError as exc:
        raise InvalidInput(f"{where}: {exc.strerror or exc}") from None
    if len(data) > MAX_INPUT_BYTES:
        raise InvalidInput(f"{where}: larger than {MAX_INPUT_BYTES >> 20} MiB (such files take kilobytes)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InvalidInput(f"{where}: not a text file") from None


def seed(where: str, value: Any) -> int:
    """``value`` if it is a seed: an integer in [0, :data:`SEED_MAX`], else :class:`InvalidInput`."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= SEED_MAX:
        raise InvalidInput(
            f"{where} must be an integer in [0, {SEED_MAX}] (an unsigned 32-bit seed), got {value!r}"
        )
    return value


def finite_number(where: str, value: Any, *, integer: bool = False) -> float:
    """``value`` if it is a finite number (an integer when asked), else :class:`InvalidInput`."""
    ok = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok or not math.isfinite(value):
        kind = "an integer" if integer else "a finite number"
        raise InvalidInput(f"{where} must be {kind}, got {value!r}")
    return value
