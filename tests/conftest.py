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


@pytest.fixture(scope="session")
def plain_panda_urdf(tmp_path_factory: pytest.TempPathFactory):
    """The Panda as a user would hand it over: example-robot-data's ``panda_collision.urdf`` with the fingers
    made fixed joints, copied into a folder of its own, no SRDF next to it."""
    import re

    from servoplan.robot.model import panda_paths

    urdf, _, _ = panda_paths()
    text = re.sub(r'(<joint name="panda_finger_joint\d" )type="prismatic"', r'\1type="fixed"', urdf.read_text())
    text = re.sub(r"<mimic[^>]*/>", "", text)
    assert text.count('type="fixed"') >= 4
    path = tmp_path_factory.mktemp("plain_panda") / "panda_plain.urdf"
    path.write_text(text)
    return path
