"""Every ```python block of README.md and docs/src/*.md runs, so that the examples cannot rot.

The blocks of one page run in order in one namespace, as a reader pasting them would, in a temporary
working directory; JAX's float64 setting is restored after each page. A block that cannot run (none
today) is marked by a `<!-- no-run -->` line right before its fence.
"""

from __future__ import annotations

import re
import traceback
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs" / "src").glob("*.md"))]
NO_RUN = "<!-- no-run -->"
_FENCE = re.compile(r"^```(?P<info>[^\n`]*)\n(?P<code>.*?)^```[ \t]*$", re.M | re.S)


@dataclass(frozen=True)
class Block:
    page: Path
    line: int  # of the fence, 1-based
    code: str
    run: bool

    @property
    def name(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def python_blocks(page: Path) -> list[Block]:
    """The page's fenced ```python blocks in order, each with its fence's line and whether it is marked no-run."""
    text = page.read_text(encoding="utf-8")
    blocks = []
    for match in _FENCE.finditer(text):
        if match["info"].strip().split(" ")[0] not in ("python", "py"):
            continue
        before = text[: match.start()].rstrip("\n").rsplit("\n", 1)[-1].strip()
        blocks.append(Block(page, text.count("\n", 0, match.start()) + 1, match["code"], before != NO_RUN))
    return blocks


def test_extraction_finds_blocks_and_markers(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("text\n\n```python\nx = 1\n```\n\n```bash\nls\n```\n<!-- no-run -->\n```python\ny = open('mine')\n```\n")
    blocks = python_blocks(page)
    assert [(b.line, b.code, b.run) for b in blocks] == [(3, "x = 1\n", True), (11, "y = open('mine')\n", False)]


def test_few_blocks_are_exempt():
    exempt = [b.name for page in PAGES for b in python_blocks(page) if not b.run]
    assert len(exempt) <= 2, exempt


def test_every_page_opens_with_a_runnable_example():
    """A docs page's first block is Python that runs, within its first lines (the README starts with prose)."""
    for page in PAGES[1:]:
        blocks = python_blocks(page)
        assert blocks and blocks[0].run and blocks[0].line <= 12, f"{page.name} does not open with a runnable example"


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_examples_run(page, tmp_path, monkeypatch):
    import jax

    blocks = [b for b in python_blocks(page) if b.run]
    if not blocks:
        pytest.skip(f"{page.name} has no python examples")
    monkeypatch.chdir(tmp_path)
    previous = jax.config.jax_enable_x64
    namespace: dict = {"__name__": "__docs__"}
    try:
        for block in blocks:
            # Padded so that tracebacks give the Markdown file's own line numbers.
            code = compile("\n" * block.line + block.code, str(block.page), "exec")
            try:
                exec(code, namespace)
            except Exception as error:
                trace = "".join(traceback.format_exception(error)[-6:])
                pytest.fail(f"{block.name}: the example fails: {type(error).__name__}: {error}\n{trace}", pytrace=False)
    finally:
        jax.config.update("jax_enable_x64", previous)
