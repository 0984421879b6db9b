"""Help texts for the command-line tools: plain text from docstrings, and the fields' own documentation."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re
import textwrap


def plain(text: str) -> str:
    """Docstring markup (``code``, :class:`x`, :mod:`y`) as plain text for ``--help``."""
    text = re.sub(r":\w+:`~?([^`]+)`", lambda m: m.group(1).split(".")[-1], text)
    return text.replace("``", "")


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (attribute docstrings are not kept at run time)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body
    docs = {}
    for node, after in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(plain(after.value.value).split())
    return docs


def field_help(cls, name: str) -> str:
    """``--help`` text of a dataclass field: its documentation and its default."""
    default = {f.name: f.default for f in dataclasses.fields(cls)}[name]
    doc = field_docs(cls).get(name, "")
    return f"{doc} (default: {default!r})" if doc else f"(default: {default!r})"
