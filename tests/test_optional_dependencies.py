"""A missing optional dependency (dask.distributed, Chromium) skips its tests and says why, except
under CI=true, where it fails them (conftest.require, used by test_distributed and test_report)."""

import json
import os
import subprocess
import sys

import pytest
from conftest import in_ci, require, require_module


@pytest.mark.parametrize("value", ["true", "TRUE", "1", "yes", " on "])
def test_under_ci_a_missing_dependency_fails(monkeypatch, value):
    monkeypatch.setenv("CI", value)
    assert in_ci()
    with pytest.raises(pytest.fail.Exception, match=r"a browser is missing and CI=.* requires it: get one"):
        require(None, "a browser", "get one")
    assert require_module("no_such_module_4711", "pip install it") is None  # its tests then fail


@pytest.mark.parametrize("value", [None, "", "false", "0", "no"])
def test_elsewhere_a_missing_dependency_skips_and_says_why(monkeypatch, value):
    if value is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", value)
    assert not in_ci()
    with pytest.raises(pytest.skip.Exception, match=r"a browser is missing \(get one\); with CI=true this"):
        require(None, "a browser", "get one")
    with pytest.raises(pytest.skip.Exception, match="'no_such_module_4711' is missing"):
        require_module("no_such_module_4711", "pip install it")


def test_a_present_dependency_neither_skips_nor_fails(monkeypatch):
    monkeypatch.setenv("CI", "true")
    require("/usr/bin/chromium", "a browser", "get one")
    assert require_module("json", "") is json


MISSING = """
import pytest
from conftest import require, require_module

thing = require_module("no_such_module_4711", "pip install it")


@pytest.fixture(autouse=True, scope="module")
def _needs_it():
    require(thing, "the Python package 'no_such_module_4711'", "pip install it")


def test_uses_it():
    pass


def test_uses_it_too():
    pass
"""


def test_under_ci_each_test_of_a_module_that_needs_a_missing_package_fails(tmp_path):
    """As test_distributed does: under CI each of its tests errors with the reason, and the rest of
    a suite still runs (elsewhere the module is skipped: the test above)."""
    test = tmp_path / "test_needs_it.py"
    test.write_text(MISSING)
    here = os.path.dirname(__file__)
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-rs",
            "-p",
            "no:cacheprovider",
            f"--rootdir={tmp_path}",
            str(test),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env={
            **os.environ,
            "CI": "true",
            "PYTHONPATH": os.pathsep.join([here, os.environ.get("PYTHONPATH", "")]),
        },
        cwd=tmp_path,
    )
    assert "2 errors" in res.stdout and res.returncode == 1, res.stdout + res.stderr
    assert res.stdout.count("'no_such_module_4711' is missing and CI='true' requires it") >= 2
