"""Shared test fixtures: where the real data live, and the rule for when they are missing.

The data directory is ``$ORIENTRACK_DATA``, by default ``<repo>/../shared/data``. If a test needs data that
are not there it is skipped, unless ``ORIENTRACK_REQUIRE_DATA=1`` (CI with data), where it fails instead.
"""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")  # before anything imports matplotlib

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
DATA_DIR = Path(os.environ.get("ORIENTRACK_DATA", REPO / ".." / "shared" / "data")).resolve()


def require_data(path: str | os.PathLike[str]) -> Path:
    """Return ``path`` (absolute, or relative to the data directory) if it exists; else skip, or fail when
    ``ORIENTRACK_REQUIRE_DATA=1``.

    Usable from any test module (``from conftest import require_data``) or as the ``require_data`` fixture.
    """
    p = Path(path)
    if not p.is_absolute():
        p = DATA_DIR / p
    if not p.exists():
        message = f"test data not found: {p} (set ORIENTRACK_DATA to the shared data directory)"
        if os.environ.get("ORIENTRACK_REQUIRE_DATA") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return p


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The shared real-data directory (skip, or fail with ORIENTRACK_REQUIRE_DATA=1, if it is missing)."""
    return require_data(DATA_DIR)


@pytest.fixture(name="require_data", scope="session")
def require_data_fixture():
    """The :func:`require_data` helper, as a fixture."""
    return require_data
