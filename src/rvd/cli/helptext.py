"""Help texts from docstrings without their reStructuredText markup (``x``, :func:`x`): what --help prints."""
from __future__ import annotations

import re

_ROLE = re.compile(r":(?:func|class|mod|meth|attr|data|obj|exc|any):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain(text: str | None) -> str:
    """``text`` with RST literals and roles turned into their bare words."""
    return _LITERAL.sub(r"\1", _ROLE.sub(r"\1", text or ""))
