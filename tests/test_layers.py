"""The package's architecture: no import cycles between its modules (the layer contracts are
import-linter's, run by `make test`), and importing it changes no global setting."""

import subprocess
import sys

import grimp


def cycles(graph: grimp.ImportGraph, modules: set[str]) -> list[list[str]]:
    """Every direct import ``a -> b`` that ``b`` imports back through some chain: the chain."""
    out = []
    for a in sorted(modules):
        for b in sorted(graph.find_modules_directly_imported_by(a)):
            if b in modules and b != a:
                back = graph.find_shortest_chain(importer=b, imported=a)
                if back:
                    out.append([a, *back])
    return out


def test_there_are_no_import_cycles():
    graph = grimp.build_graph("auvjax")
    found = cycles(graph, {m for m in graph.modules if m != "auvjax"})
    assert found == [], found


def test_the_cycle_finder_finds_a_planted_cycle():
    graph = grimp.ImportGraph()
    for m in ("p", "p.a", "p.b", "p.c"):
        graph.add_module(m)
    graph.add_import(importer="p.a", imported="p.b")
    graph.add_import(importer="p.b", imported="p.c")
    graph.add_import(importer="p.c", imported="p.a")
    assert ["p.a", "p.b", "p.c", "p.a"] in cycles(graph, {"p.a", "p.b", "p.c"})


def test_importing_auvjax_changes_no_global_setting():
    # the raw rcParams entry: reading it through get_backend() would itself pick a backend
    code = (
        "import sys, jax, matplotlib\n"
        "def state():\n"
        "    return jax.config.jax_enable_x64, dict.__getitem__(matplotlib.rcParams, 'backend')\n"
        "before = state()\n"
        "import auvjax, auvjax.studies.sweep, auvjax.viz.plots, auvjax.viz.report\n"
        "assert state() == before, (before, state())\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    assert_runs(code)


def test_a_sweep_starts_without_matplotlib_or_scipy_stats():
    # about a second of imports that a sweep does beside its first compilation, not before it
    code = (
        "import sys\n"
        "from auvjax import cli\n"
        "cli.build_parser()\n"
        "import auvjax.studies.sweep, auvjax.studies.tune, auvjax.studies.trajectory\n"
        "late = [m for m in ('matplotlib', 'scipy.stats') if m in sys.modules]\n"
        "assert not late, late\n"
    )
    assert_runs(code)


def assert_runs(code: str) -> None:
    """``code`` passes in a fresh interpreter (what importing does is seen from nothing imported)."""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
