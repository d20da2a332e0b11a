"""The ``auvjax`` command line: one module per command, each parsing its flags, calling one study
and printing its summary; no dynamics here.

Every command module has ``NAME``, ``add_parser(subparsers)`` and ``run(args) -> exit code``
(after MNE-Python's ``mne/commands``). Every mistake in the input is reported as one line on
stderr with exit code 2, before any compute: a study's refusal names its parameter, and this
module writes it as the command's flag. The program turns on JAX's 64-bit mode (float64 checks
and references need it; float32 sweeps cast explicitly); importing the library does not.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ..systems.schema import InvalidInput
from . import (
    bench,
    certify,
    check,
    conditions,
    controllers,
    estimate,
    explore,
    export,
    falsify,
    iss,
    plants,
    references,
    regions,
    report,
    reproduce,
    sweep,
    trajectory,
    tune,
)
from ._common import Parser, Session, check_shared, flag_spelling

#: The commands, in the order ``auvjax --help`` lists them.
COMMANDS = (
    reproduce,
    sweep,
    trajectory,
    estimate,
    bench,
    conditions,
    check,
    iss,
    regions,
    report,
    explore,
    export,
    falsify,
    certify,
    tune,
    controllers,
    plants,
    references,
)


def build_parser() -> Parser:
    parser = Parser(prog="auvjax", description="The auvjax command line: parse, validate, call, write.")
    parser.add_argument("--version", action="version", version=_version())
    parser.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="do not keep compiled kernels between runs (default: in $AUVJAX_CACHE_DIR or "
        "~/.cache/auvjax/jax)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        p = command.add_parser(sub)
        p.set_defaults(func=command.run, spell=flag_spelling(p))
    return parser


def cache_dir() -> Path:
    """Where compiled kernels are kept between runs: ``$AUVJAX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/auvjax/jax`` (``~/.cache/auvjax/jax``)."""
    if os.environ.get("AUVJAX_CACHE_DIR"):
        return Path(os.environ["AUVJAX_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "auvjax" / "jax"


def _compile_cache() -> None:
    """JAX's persistent compilation cache: a second run of the same sweep skips compiling. A
    folder that cannot be written just turns it off."""
    import jax

    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


def _version() -> str:
    from .. import __version__

    return f"auvjax {__version__}"


def main(argv: list[str] | None = None, *, one_shot: bool = False) -> int:
    """Run one command (``argv``: its words, default ``sys.argv[1:]``); returns its exit code.
    ``one_shot``: this process runs it, then exits (:func:`entry`)."""
    session = Session(one_shot=one_shot)
    spell = None
    _plain_warnings()
    try:
        args = build_parser().parse_args(argv)
        spell = args.spell
        args.session = session
        check_shared(args)
        import jax

        jax.config.update("jax_enable_x64", True)
        if not args.no_compile_cache:
            _compile_cache()
        session.freeze_imports()
        with session.held:
            return args.func(args)
    except InvalidInput as exc:
        msg = str(exc.named(spell)) if spell is not None else str(exc)
        print(msg if msg.startswith("auvjax") else f"auvjax: error: {msg}", file=sys.stderr)
        session.remove_unused()
        return 2
    except KeyboardInterrupt:
        print("auvjax: interrupted", file=sys.stderr)
        return 130


def _plain_warnings() -> None:
    """auvjax's own warnings (a turn the vehicle cannot fly, a step the guard doubts) as one line,
    ``auvjax: warning: ...``, not Python's ``file:line: RuntimeWarning: ...``."""
    import warnings

    default = warnings.showwarning
    if getattr(default, "auvjax", False):
        return

    shown = set()

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, RuntimeWarning) and f"{Path(__file__).parents[1]}" in str(filename):
            if str(message) not in shown:  # (once per process, whichever call site warns)
                shown.add(str(message))
                print(f"auvjax: warning: {message}", file=sys.stderr)
        else:
            default(message, category, filename, lineno, file, line)

    show.auvjax = True
    warnings.showwarning = show


def entry() -> None:
    """The console script: :func:`main`, then out without Python's teardown once every file is
    written and closed (shutting down XLA's thread pools takes a while)."""
    code = main(one_shot=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
