"""A griffe extension for the API pages: the docstrings' Sphinx roles become cross-references.

auvjax's docstrings are written for Sphinx (``:class:`~auvjax.systems.base.System```,
``:func:`run```, ``:mod:`auvjax.sim```). mkdocstrings renders Markdown, where such a role would
show as ``:class:`` followed by code. Before the docstrings are parsed, each role is rewritten:

- its target is resolved as Sphinx would, in the scope of the object whose docstring it is (its
  members, its imports, then its parents'), or taken as written when it is a full path;
- a target that exists in the package becomes an optional autoref (``<autoref optional ...>``):
  a link where the target is rendered on some page, code text where it is not (a private helper,
  a module the API page does not list), never a warning;
- a target that does not exist becomes code text and is logged; with the option
  ``warn_unresolved: true`` it is a warning, which fails ``mkdocs build --strict``.

The title is Sphinx's: the last component with ``~``, the explicit one of ``title <target>``,
else the target as written. RST's ``text::`` before a literal block becomes ``text:`` (the block,
indented, is Markdown's code block already), and the docstrings' ``SPEC.md``, the reconstruction
of the paper they cite by its old file name, becomes a link to ``docs/model.md``.
"""

from __future__ import annotations

import html
import logging
import re
from typing import Any

import griffe

_log = logging.getLogger("mkdocs.plugins.auvjax_roles")

ROLE = re.compile(
    r":(?:py:)?(?P<role>class|func|meth|mod|data|attr|exc|obj|const):"
    r"`(?P<tilde>~)?(?P<body>[^`]+)`"
)
EXPLICIT = re.compile(r"^(?P<title>.*?)\s*<(?P<target>[^>]+)>$")
LITERAL = re.compile(r"(?m)(\S)::$")
# the docstrings cite the reconstruction of the paper by its old file name; it is docs/model.md
SPEC = re.compile(r"``SPEC\.md``|`SPEC\.md`|\bSPEC\.md\b")
MODEL = '<autoref identifier="the-model-in-equations"><code>docs/model.md</code></autoref>'


class SphinxRoles(griffe.Extension):
    def __init__(self, warn_unresolved: bool = False) -> None:
        super().__init__()
        self.warn_unresolved = warn_unresolved
        self.unresolved: list[tuple[str, str]] = []

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        for obj in _walk(pkg):
            doc = obj.docstring
            if doc is None or not doc.value:
                continue
            doc.value = self.rewrite(doc.value, obj, loader)

    def rewrite(self, text: str, obj: griffe.Object, loader: griffe.GriffeLoader) -> str:
        def role(m: re.Match) -> str:
            body = m["body"].strip()
            explicit = EXPLICIT.match(body)
            target = explicit["target"].strip() if explicit else body
            target = target.lstrip("~.")
            if explicit:
                title = explicit["title"]
            elif m["tilde"]:
                title = target.rsplit(".", 1)[-1]
            else:
                title = target
            path = _resolve(target, obj, loader)
            code = f"<code>{html.escape(title)}</code>"
            if path is None:
                self.unresolved.append((obj.path, m[0]))
                log = _log.warning if self.warn_unresolved else _log.info
                log("%s: %s does not resolve; rendered as code text", obj.path, m[0])
                return code
            return f'<autoref identifier="{html.escape(path)}" optional>{code}</autoref>'

        return SPEC.sub(MODEL, LITERAL.sub(r"\1:", ROLE.sub(role, text)))


def _walk(obj: griffe.Object):
    yield obj
    for member in obj.members.values():
        if member.is_alias:
            continue
        yield from _walk(member)


def _exists(path: str, loader: griffe.GriffeLoader) -> str | None:
    """The canonical path of ``path`` when it names an object of a loaded package."""
    try:
        found = loader.modules_collection[path]
    except (KeyError, ValueError):
        return None
    try:
        return found.final_target.path if found.is_alias else found.path
    except (griffe.AliasResolutionError, griffe.CyclicAliasError):
        return found.path


def _resolve(target: str, obj: griffe.Object, loader: griffe.GriffeLoader) -> str | None:
    """Sphinx's lookup: the name in ``obj``'s scope (members, imports, parents), else the full
    path as written."""
    head, _, rest = target.partition(".")
    scope = obj if obj.is_module or obj.is_class else obj.parent
    while scope is not None:
        try:
            found = scope.resolve(head)
        except griffe.NameResolutionError:
            break
        path = _exists(f"{found}.{rest}" if rest else found, loader)
        if path is not None:
            return path
        break
    return _exists(target, loader)
