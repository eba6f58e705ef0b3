"""One demo session (default pipeline on the shipped recording) shared by the viz tests."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def session(tmp_path_factory) -> Path:
    from kinlog.pipeline.demo import run_demo

    return run_demo(tmp_path_factory.mktemp("demo") / "s").session_dir
