"""Test-session settings shared by every test package."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_cache_dir(tmp_path_factory: pytest.TempPathFactory):
    """Generated files (the SRDFs of URDFs given without one) go to a per-session folder, not ``~/.cache``;
    subprocesses (CLI tests, servers) inherit it."""
    old = os.environ.get("SERVOPLAN_CACHE_DIR")
    os.environ["SERVOPLAN_CACHE_DIR"] = str(tmp_path_factory.mktemp("servoplan-cache"))
    yield
    if old is None:
        os.environ.pop("SERVOPLAN_CACHE_DIR", None)
    else:
        os.environ["SERVOPLAN_CACHE_DIR"] = old
