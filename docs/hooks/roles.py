"""MkDocs hook: the docstrings name objects with Sphinx roles (``:class:`Shield```); in the
rendered API pages the role's prefix is dropped and the name kept as code."""

from __future__ import annotations

import re

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):(?=<code>)")


def on_page_content(html: str, **kwargs) -> str:
    return ROLE.sub("", html)
