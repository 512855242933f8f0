"""``tools/container_smoke.sh`` on a machine without a container engine: a clear skip (exit 0), and usage errors exit
2. (The real build-and-run is ``tools/test.sh``'s last step, which runs the script itself.)"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "tools" / "container_smoke.sh"
#: the programs the script needs besides an engine
TOOLS = ("bash", "mktemp", "dirname", "sed", "awk", "cat", "rm", "date", "timeout", "head", "tail", "grep", "ls",
         "python3", "sleep")


def run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    """The script with a PATH that holds its tools but neither podman nor docker."""
    bindir = tmp_path / "bin"
    bindir.mkdir(exist_ok=True)
    for tool in TOOLS:
        found = shutil.which(tool)
        if found and not (bindir / tool).exists():
            (bindir / tool).symlink_to(found)
    env = {"PATH": str(bindir), "HOME": str(tmp_path)}
    return subprocess.run([str(bindir / "bash"), str(SCRIPT), *args], capture_output=True, text=True, timeout=120,
                          env=env, stdin=subprocess.DEVNULL, cwd=tmp_path)


def test_no_engine_is_a_clear_skip_that_leaves_nothing_behind(tmp_path: Path) -> None:
    before = set(Path("/tmp").glob("servoplan-smoke.*"))
    r = run(tmp_path)
    assert r.returncode == 0, r.stderr
    assert "container-smoke: SKIPPED: no container engine (podman or docker with a running daemon)" in r.stdout
    assert set(Path("/tmp").glob("servoplan-smoke.*")) <= before  # its scratch folder is removed on exit


def test_an_engine_that_does_not_answer_is_not_used(tmp_path: Path) -> None:
    bindir = tmp_path / "bin"
    bindir.mkdir()
    fake = bindir / "docker"
    fake.write_text("#!/bin/sh\necho 'Cannot connect to the Docker daemon' >&2\nexit 1\n")
    fake.chmod(0o755)
    r = run(tmp_path)
    assert r.returncode == 0, r.stderr
    assert "docker is installed but does not answer" in r.stdout and "SKIPPED: no container engine" in r.stdout


def test_usage_errors_exit_2(tmp_path: Path) -> None:
    assert run(tmp_path, "--no-such-option").returncode == 2
    assert run(tmp_path, "--timeout", "soon").returncode == 2
    usage = run(tmp_path, "--help")
    assert usage.returncode == 0 and "bash tools/container_smoke.sh" in usage.stdout
