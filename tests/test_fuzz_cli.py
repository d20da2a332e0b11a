"""Fuzzing every subcommand's flags and every kind of input file: each input is either refused with
one line and exit code 2, or accepted and reaches its computation (stopped there by a sentinel, so
that hundreds of examples take seconds), never a traceback."""

import contextlib
import io
import math
from pathlib import Path

import pytest
from conftest import Ran, ran, stop_before_computing
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from auvjax import cli
from auvjax.sim import executors


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    texts = {
        "good.toml": "[sim]\nt_final = 2.0\ndt = 0.1\n[grid]\nV_C = { values = [0.0, 0.2] }\n",
        "vehicle.toml": "[base]\nm22 = 45.0\nu_d = 2.0\nr_d = 0.3\nk1 = 1.2\n",
        "ilos.toml": "[system]\ncontroller = 'ilos'\n[sim]\nt_final = 2.0\n",
        "bad.toml": "[sim\ndt = ",
        "weird.toml": "[base]\nm11 = nan\n[grid]\nk1 = { values = [inf] }\n",
        "regions.toml": "[[plane]]\nx = 'k1'\ny = 'r_d'\nx_range = { values = [1.0] }\n"
        "y_range = { values = [0.4] }\nfixed = { k3 = 3.0, k4 = 2.0 }\n",
        "gains.csv": "k1,k2,k3,k4,r_d\n1,1.59,3,2,0.4\n",
        "gains_nan.csv": "k1,k2,k3,k4,r_d\n1,,3,2,0.4\nnan,1,1,1,0.4\n",
        "gains_text.csv": "k1,k2,k3,k4,r_d\na,b,c,d,e\n",
        "gains_cols.csv": "x,y\n1,2\n",
        "empty.csv": "",
    }
    for name, text in texts.items():
        (d / name).write_text(text)
    (d / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (d / "binary.csv").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(200)))
    sweep_dir = d / "sweepdir"
    sweep_dir.mkdir()
    (sweep_dir / "metadata.json").write_text("[1, 2]")
    (sweep_dir / "results.parquet").write_bytes(b"PAR1garbagePAR1")
    (d / "a_file").write_text("not a folder")
    return d


# plausible values several times over, so that examples get past the first flag to the deeper checks
NUMBERS = ["1", "2", "0.5", "0.02", "4"] * 4 + [
    "0",
    "-1",
    "3",
    "1e9",
    "1e-9",
    "nan",
    "inf",
    "-inf",
    "abc",
    "",
    "1e400",
    "1e308",  # finite, but past what the model can multiply
    "1e-300",
    "4294967296",  # one past the largest seed
]


def strings(d: Path):
    names = [
        "good.toml",
        "vehicle.toml",
        "ilos.toml",
        "bad.toml",
        "weird.toml",
        "binary.toml",
        "regions.toml",
    ]
    names += ["gains.csv", "gains_nan.csv", "gains_text.csv", "gains_cols.csv", "empty.csv", "binary.csv"]
    paths = [str(d / n) for n in names] + [str(d / "sweepdir"), str(d / "missing"), str(d / "a_file")]
    return paths + [
        str(d / "a_file" / "below"),
        "ilos",
        "yang-li-2016",
        "nope",
        "json:nope",
        "tcp://127.0.0.1:1",
    ]


def subcommands():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return {name: p for name, p in sub.choices.items()}


COMMANDS = subcommands()


@st.composite
def argv(draw, d):
    name = draw(st.sampled_from(sorted(COMMANDS)))
    words = [name]
    pool = strings(d)
    for action in COMMANDS[name]._actions:
        if not action.option_strings:  # positional
            if action.dest != "help" and (action.nargs != "?" or draw(st.booleans())):
                words.append(draw(st.sampled_from(pool)))
            continue
        if action.dest == "help" or (not action.required and draw(st.integers(0, 2)) > 0):
            continue  # each optional flag is given a third of the time
        flag = action.option_strings[0]
        if action.nargs == 0:
            words.append(flag)
        elif action.choices:
            words += [flag, draw(st.sampled_from([*action.choices, "bogus"]))]
        elif action.type in (int, float):
            words += [flag, draw(st.sampled_from(NUMBERS))]
        elif action.dest == "out":
            words += [flag, str(d / "out" / draw(st.sampled_from(["a", "b"])))]
        else:
            words += [flag, draw(st.sampled_from(pool))]
    return words


@settings(
    max_examples=500,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_every_command_refuses_bad_input_in_one_line_or_runs(data, files):
    words = data.draw(argv(files))
    original_connect = executors.connect

    def connect(scheduler):
        if scheduler.startswith("local:"):
            return (
                original_connect("local:0")
                if not scheduler[6:].isdigit() or int(scheduler[6:]) < 1
                else ran()
            )
        return original_connect(scheduler)

    out, err = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        stop_before_computing(mp, files)
        mp.setattr(executors, "connect", connect)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = cli.main(words)
            except Ran:
                return
            except SystemExit as exc:  # --help, --version
                assert exc.code == 0, words
                return
    message = err.getvalue().strip()
    assert code in (0, 1, 2), (words, code, message)
    if code == 2:
        lines = message.splitlines()
        assert len(lines) == 1 and lines[0].startswith("auvjax") and "Traceback" not in message, (
            words,
            message,
        )
    assert not math.isnan(code)
