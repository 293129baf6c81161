"""The documentation site builds with warnings as errors, shows its formulas as MathML, needs no network,
and lists every public name on its API page."""

from __future__ import annotations

import html
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site") / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(DOCS / "mkdocs.yml"), "-d", str(out)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return out


def _pages(site: Path) -> dict[str, str]:
    """Each nav page's source name (``fitting.md``) and its built HTML."""
    return {
        ("index" if p.parent == site else p.parent.name) + ".md": p.read_text(encoding="utf-8")
        for p in [site / "index.html", *sorted(site.glob("*/index.html"))]
        if p.parent.name not in ("search", "assets")
    }


class _Text(HTMLParser):
    """The text a reader sees in a page's article: outside <code>, <pre> and <math>, in its source's escaping."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.skip = 0
        self.article = 0
        self.parts: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.article += tag == "article"
        self.skip += tag in ("code", "pre", "math", "script", "style")

    def handle_endtag(self, tag):
        self.article -= tag == "article"
        self.skip -= tag in ("code", "pre", "math", "script", "style")

    def handle_data(self, data):
        if self.article and not self.skip:
            self.parts.append(data)


def _text(page_html: str) -> str:
    parser = _Text()
    parser.feed(page_html)
    return "".join(parser.parts)


def _formulas(source: str) -> int:
    """The formulas of a Markdown page, as arithmatex sees them: $...$ inline and $$...$$ blocks outside code."""
    prose = re.sub(r"```.*?```", "", source, flags=re.S)
    prose = re.sub(r"`[^`\n]*`", "", prose)
    blocks = len(re.findall(r"\$\$.+?\$\$", prose, flags=re.S))
    inline = len(re.findall(r"(?<![\\$])\$(?!\$)[^$\n]+?(?<![\\$])\$(?!\$)", re.sub(r"\$\$.+?\$\$", "", prose, flags=re.S)))
    return blocks + inline


def test_docs_build_strict(site):
    assert (site / "index.html").exists()
    assert set(_pages(site)) == {p.name for p in (DOCS / "src").glob("*.md")}


def test_formulas_are_mathml(site):
    pages = _pages(site)
    with_formulas = 0
    for name, page in pages.items():
        text = _text(page)
        for raw in ("\\(", "\\)", "\\[", "\\]", "$$"):
            assert raw not in text, f"{name}: raw maths delimiter {raw!r} left in the page: ...{text[text.index(raw) - 60:text.index(raw) + 60]}..."
        expected = _formulas((DOCS / "src" / name).read_text(encoding="utf-8"))
        found = len(re.findall(r"<math\b", page))
        assert found == expected, f"{name}: {found} <math> elements for {expected} formulas in the source"
        assert 'class="arithmatex"' not in page or found, name
        # latex2mathml keeps a command it does not know as text: no backslash may reach a formula.
        for formula in re.findall(r"<math\b.*?</math>", page, flags=re.S):
            shown = html.unescape(re.sub(r"<[^>]+>", "", formula))
            assert "\\" not in shown, f"{name}: an unconverted command in {shown!r}"
        with_formulas += expected > 0
    assert with_formulas >= 5  # method, conventions, surfaces, evaluation, fitting


def test_site_needs_no_network(site):
    """Stylesheets, scripts, fonts and images come with the site (the maths font included)."""
    for name, page in _pages(site).items():
        for tag, url in re.findall(r"<(link|script|img)\b[^>]*?(?:href|src)=\"([^\"]+)\"", page):
            assert not re.match(r"(https?:)?//", url), f"{name}: <{tag}> loads {url}"
    css = (site / "stylesheets" / "extra.css").read_text(encoding="utf-8")
    font = re.search(r'url\("\.\./(fonts/[^"]+)"\)', css)
    assert font and (site / font[1]).stat().st_size > 10_000


def test_api_page_lists_every_public_name(site):
    """Each name of ``subdiv_jax.__all__`` has an entry under its own name (the lazily imported ones too:
    mkdocstrings follows their ``TYPE_CHECKING`` imports), rendered with that name."""

    import subdiv_jax

    page = (site / "api" / "index.html").read_text(encoding="utf-8")
    entries = set(re.findall(r'^::: (subdiv_jax(?:\.\w+)*)$', (DOCS / "src" / "api.md").read_text(encoding="utf-8"), re.M))
    for name in subdiv_jax.__all__:
        assert f"subdiv_jax.{name}" in entries, f"api.md has no '::: subdiv_jax.{name}'"
        assert f'id="subdiv_jax.{name}"' in page, f"the API page renders no entry for subdiv_jax.{name}"
        shown = html.unescape(re.sub(r"<[^>]+>", "", page))
        assert f"subdiv_jax.{name}" in shown, f"the API page does not show the name subdiv_jax.{name}"


def test_docstring_roles_show_as_code(site):
    """Sphinx roles of the docstrings (:class:`~a.B`) become the code they name, not text with a role prefix."""
    for name, page in _pages(site).items():
        shown = html.unescape(re.sub(r"<[^>]+>", "", page))
        role = re.search(r":(class|func|meth|mod|attr|data|exc|obj):\S", shown)
        assert role is None, f"{name}: {shown[role.start() - 40:role.end() + 40]!r}"
    assert "<code>CurveScheme</code>" in (site / "curves" / "index.html").read_text(encoding="utf-8")
