"""Layering and import hygiene: lower layers never import higher ones."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "subdiv_jax"
# Data flows left to right; a module may import its own layer and those before it.
LAYERS = ["data", "rules", "exact", "tables", "topology", "evaluation", "tessellation", "fitting", "cli"]
TOP_LEVEL_MODULES = {"cli": "cli", "demo": "cli"}
NO_JAX = {"data", "rules", "exact", "tables", "topology"}


def _layer_of(module_path: Path) -> str:
    relative = module_path.relative_to(PACKAGE)
    if len(relative.parts) == 1:
        return TOP_LEVEL_MODULES.get(relative.stem, "cli")
    return relative.parts[0]


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


MODULES = [p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE]


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_upward_imports(path):
    layer = _layer_of(path)
    rank = LAYERS.index(layer)
    for name in _imports(path):
        if name.startswith("subdiv_jax."):
            target = name.split(".")[1]
            target_layer = TOP_LEVEL_MODULES.get(target, target)
            assert LAYERS.index(target_layer) <= rank, f"{path.name} ({layer}) imports {name}"
        if layer in NO_JAX:
            assert name.split(".")[0] not in {"jax", "jaxlib", "equinox", "optimistix"}, f"{path.name} imports {name}"


def test_exact_layers_do_not_load_jax_and_import_changes_no_global_state():
    code = (
        "import sys; import subdiv_jax, subdiv_jax.exact, subdiv_jax.tables; "
        "assert 'jax' not in sys.modules, 'exact layers loaded jax'; "
        "subdiv_jax.ClosedCurve; import jax; "
        "assert not jax.config.jax_enable_x64, 'import flipped jax_enable_x64'; print('ok')"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr


def test_shipped_examples_load_and_unknown_names_are_refused():
    import subdiv_jax as sj

    cage = sj.load_cage(sj.example_path("spot"))
    assert (len(cage.vertices), len(cage.faces)) == (188, 180)
    with pytest.raises(ValueError, match="shipped examples"):
        sj.example_path("teapot")


def test_lazy_names_are_the_type_checking_imports():
    """The names the package loads on first use (``_LAZY``) are what its ``if TYPE_CHECKING:`` block imports, from
    the same modules (static readers, mkdocstrings among them, see them there), and each is in ``__all__``."""
    import subdiv_jax

    tree = ast.parse((PACKAGE / "__init__.py").read_text())
    blocks = [node for node in tree.body if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING"]
    assert len(blocks) == 1
    imported = {alias.name: node.module for node in blocks[0].body if isinstance(node, ast.ImportFrom) for alias in node.names}
    assert imported == subdiv_jax._LAZY and set(imported) <= set(subdiv_jax.__all__)
