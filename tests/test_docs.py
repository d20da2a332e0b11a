"""The docs stay true to the code and to themselves: the command-line reference names every
command and flag of the parser, the README stays short, every relative link resolves, the old
file name SPEC.md is gone, and the controller page's examples run as written. (`make docs` builds
the site with ``mkdocs build --strict``, which also fails on a broken link or cross-reference.)"""

import argparse
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"


def pages() -> list[Path]:
    """The docs' Markdown pages (not the figures' folder, a link to results/)."""
    return sorted(p for p in DOCS.rglob("*.md") if (DOCS / "results") not in p.parents)


def sections(text: str) -> dict[str, str]:
    """``## `auvjax NAME` `` heading -> that section's text."""
    parts = re.split(r"^## `auvjax (\w+)`$", text, flags=re.M)
    return dict(zip(parts[1::2], parts[2::2], strict=True))


def test_the_cli_reference_names_every_command_and_flag():
    from auvjax.cli import build_parser

    parser = build_parser()
    text = (DOCS / "cli.md").read_text()
    for action in parser._actions:
        for flag in action.option_strings:
            if flag.startswith("--") and flag != "--help":
                assert f"`{flag}`" in text, f"docs/cli.md: the top-level {flag} is missing"
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    found = sections(text)
    assert set(found) == set(sub.choices), (
        f"docs/cli.md: commands missing {sorted(set(sub.choices) - set(found))}, "
        f"not in the parser {sorted(set(found) - set(sub.choices))}"
    )
    for name, command in sub.choices.items():
        flags = [f for a in command._actions for f in a.option_strings if f.startswith("--")]
        for flag in flags:
            if flag == "--help":
                continue
            assert re.search(rf"`{re.escape(flag)}[` ]", found[name]), (
                f"docs/cli.md: auvjax {name} {flag} is missing from its section"
            )


def test_the_readme_stays_short():
    lines = README.read_text().splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines; move the new material to docs/"


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def links(text: str) -> list[str]:
    """The targets of a page's inline Markdown links and images, outside code."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    return LINK.findall(text)


def test_every_relative_link_resolves():
    broken = []
    checked = 0
    for page in [README, *pages()]:
        for target in links(page.read_text()):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a URL or an anchor on the same page (mkdocs checks those)
            path = target.split("#", 1)[0]
            checked += 1
            if not (page.parent / path).exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, "links to missing files:\n" + "\n".join(broken)
    assert checked > 100  # the pattern still finds the links


def test_no_page_cites_spec_md():
    """The reconstruction of the paper is docs/model.md; SPEC.md was its name outside the repo."""
    citing = [str(p.relative_to(ROOT)) for p in [README, *pages()] if "SPEC.md" in p.read_text()]
    assert not citing, f"SPEC.md is cited in {citing}; the file is docs/model.md"


def test_the_api_page_renders_modules_that_exist():
    names = re.findall(r"^::: ([\w.]+)$", (DOCS / "api.md").read_text(), flags=re.M)
    assert len(names) >= 10
    missing = [n for n in names if importlib.util.find_spec(n) is None]
    assert not missing, f"docs/api.md renders modules that do not exist: {missing}"


def blocks(path: Path) -> list[tuple[str, str]]:
    return re.findall(r"```(\w+)\n(.*?)```", path.read_text(), re.S)


def test_the_controller_page_repeats_the_readme_example():
    text = README.read_text()
    section = text[text.index("## Your own controller") :]
    section = section[: section.index("\n## ", 1)]
    readme = re.findall(r"```(\w+)\n(.*?)```", section, re.S)
    assert blocks(DOCS / "controller.md")[:3] == readme


def test_the_controller_page_examples_run_as_written(tmp_path):
    """Its stateful controller, plant and spec (each block's first line names its file), and the
    Python that runs them; the first three blocks are the README's, run by test_readme."""
    code = []
    for lang, body in blocks(DOCS / "controller.md")[3:]:
        first = body.splitlines()[0]
        named = re.fullmatch(r"# (\w+\.(?:py|toml))", first)
        if named:
            (tmp_path / named[1]).write_text(body)
        elif lang == "python":
            code.append(body)
    assert {p.name for p in tmp_path.iterdir()} == {"my_integral.py", "my_plant.py", "pi_pursuit.toml"}
    check = """
from auvjax.studies import spec as spec_mod
spec = spec_mod.load("pi_pursuit.toml")
assert spec.n_cases == 48 and {a.name for a in spec.grid} == {"k_i", "d_q"}
assert type(mine).__name__ == "TwelveState"
assert len(table) == 3 and (table["status"] == "ok").all(), table
"""
    res = subprocess.run(
        [sys.executable, "-W", "error", "-c", "\n".join(code) + check],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
