"""MkDocs hook: Sphinx cross-reference roles in docstrings (:class:`~a.b.C`) show as the code they name.

The library's docstrings use Sphinx roles; mkdocstrings' Google-style parser leaves them as text
(":class:" before the code), which a reader would trip over. A ``~`` keeps the last component only.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:class|func|meth|mod|attr|data|exc|obj):<code>(~?)([^<]*)</code>")


def _shown(match: re.Match) -> str:
    name = match[2].rsplit(".", 1)[-1] if match[1] else match[2]
    return f"<code>{name}</code>"


def on_page_content(html_text: str, page, config, files) -> str:
    return _ROLE.sub(_shown, html_text)
