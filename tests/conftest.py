import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture
def x64():
    """Run a test with 64-bit JAX types, restoring the user's setting afterwards."""
    import jax

    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)


def _configure_hypothesis() -> None:
    """Keep Hypothesis' example database out of the source tree."""
    import tempfile

    from hypothesis import settings
    from hypothesis.configuration import set_hypothesis_home_dir
    from hypothesis.database import DirectoryBasedExampleDatabase

    home = Path(tempfile.gettempdir()) / "subdiv-jax-hypothesis"
    set_hypothesis_home_dir(str(home))
    settings.register_profile("subdiv-jax", database=DirectoryBasedExampleDatabase(str(home / "examples")), deadline=None)
    settings.load_profile("subdiv-jax")


_configure_hypothesis()


@pytest.fixture(autouse=True, scope="session")
def _table_cache_in_a_temporary_directory(tmp_path_factory):
    """Tests never read or write the user's table cache."""
    import os

    previous = os.environ.get("SUBDIV_JAX_CACHE")
    os.environ["SUBDIV_JAX_CACHE"] = str(tmp_path_factory.mktemp("table-cache"))
    # xdist already runs a test per core: table workers on top would only contend (test_table_pool sets its own).
    previous_workers = os.environ.get("SUBDIV_JAX_WORKERS")
    os.environ.setdefault("SUBDIV_JAX_WORKERS", "1")
    yield
    if previous_workers is None:
        os.environ.pop("SUBDIV_JAX_WORKERS", None)
    if previous is None:
        os.environ.pop("SUBDIV_JAX_CACHE", None)
    else:
        os.environ["SUBDIV_JAX_CACHE"] = previous
