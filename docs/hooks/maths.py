"""MkDocs hook: arithmatex's generic maths becomes MathML when the site is built.

Browsers render MathML natively (Chromium >= 109, Firefox, Safari), so the
site needs no JavaScript renderer and no network to show formulas.
"""

from __future__ import annotations

import html
import re

from latex2mathml.converter import convert

# pymdownx.arithmatex (generic: true) wraps inline maths as \(...\) in a span, display maths as \[...\] in a div.
_MATHS = re.compile(r'<(?P<tag>span|div) class="arithmatex">(?P<tex>.*?)</(?P=tag)>', re.S)
_DELIMITERS = {"span": ("\\(", "\\)", "inline"), "div": ("\\[", "\\]", "block")}
# TeX spaces a minus after an opening bracket, a relation or a comma as a sign, a slash as a letter and
# bars as fences; latex2mathml writes them as plain <mo>, which browsers space as binary operators.
_UNSPACED = '<mo lspace="0" rspace="0"'
_SIGN = re.compile(
    r"(<mrow>|<mo[^>]*>(?:&#x00028;|\(|\[|&#x0007B;|&#x0003D;|&#x0002C;|&#x02264;|&#x02265;|&#x0003C;|&#x0003E;)</mo>)"
    r"<mo>(&#x02212;)</mo>"
)
_FENCE_OR_SLASH = re.compile(r"<mo((?: (?:stretchy|minsize|maxsize)=\"[^\"]*\")*)>(&#x0007C;|\||&#x02016;|&#x0002F;)</mo>")


def to_mathml(tag: str, escaped_tex: str) -> str:
    """One arithmatex element as the same element holding a MathML <math>."""
    opening, closing, display = _DELIMITERS[tag]
    tex = html.unescape(escaped_tex).strip()
    if not (tex.startswith(opening) and tex.endswith(closing)):
        raise ValueError(f"arithmatex {tag} without its {opening} ... {closing} delimiters: {tex[:80]!r}")
    mathml = convert(tex[len(opening) : -len(closing)], display=display)
    mathml = _SIGN.sub(lambda m: f"{m[1]}{_UNSPACED}>{m[2]}</mo>", mathml)
    mathml = _FENCE_OR_SLASH.sub(lambda m: f"{_UNSPACED}{m[1]}>{m[2]}</mo>", mathml)
    return f'<{tag} class="arithmatex">{mathml}</{tag}>'


def on_page_content(html_text: str, page, config, files) -> str:
    try:
        return _MATHS.sub(lambda m: to_mathml(m["tag"], m["tex"]), html_text)
    except Exception as error:  # name the page: a formula latex2mathml cannot read fails the build
        raise ValueError(f"{page.file.src_path}: {error}") from error
