#!/usr/bin/env python3
"""Check the import contracts of ``pyproject.toml`` (``[tool.importlinter]``) with import-linter.

The source folders are mapped onto ``servoplan.*`` by setuptools' ``package-dir`` (``robot/`` is
``servoplan.robot``, ...), which import-linter cannot follow: it reads a package from one folder. This script
lays the package out as it is installed (the ``.py`` files of every package in ``packages``, copied into
``<tmp>/servoplan/...``), then runs ``lint-imports`` on that copy with the project's configuration.

    python tools/lint_imports.py                 # the repository this script is in
    python tools/lint_imports.py --root DIR      # another checkout (a tree with pyproject.toml)

Exit status: lint-imports' (0 = every contract kept, 1 = a contract broken), 2 for a usage error.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path


def package_dirs(root: Path) -> dict[str, Path]:
    """Every package of ``pyproject.toml``'s ``packages`` -> its source folder under ``root``."""
    tool = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapping: dict[str, str] = tool.get("package-dir", {})
    out = {}
    for package in tool["packages"]:
        # the longest mapped prefix decides (servoplan.robot.checking -> robot/checking)
        parts = package.split(".")
        for n in range(len(parts), 0, -1):
            prefix = ".".join(parts[:n])
            if prefix in mapping:
                out[package] = root / mapping[prefix] / Path(*parts[n:])
                break
        else:
            out[package] = root / Path(*parts)
    return out


def lay_out(root: Path, dest: Path) -> None:
    """Copy the ``.py`` files of every package under ``root`` to ``dest`` as the installed layout."""
    for package, src in package_dirs(root).items():
        if not src.is_dir():
            raise SystemExit(f"lint_imports: package {package}: no folder {src}")
        target = dest / Path(*package.split("."))
        target.mkdir(parents=True, exist_ok=True)
        for f in src.glob("*.py"):
            shutil.copy2(f, target / f.name)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1],
                        help="the project folder (with pyproject.toml); default: this repository")
    args = parser.parse_args(argv)
    root = args.root.resolve()
    if not (root / "pyproject.toml").is_file():
        print(f"lint_imports: no pyproject.toml in {root}", file=sys.stderr)
        return 2
    exe = shutil.which("lint-imports", path=os.pathsep.join([str(Path(sys.executable).parent),
                                                             os.environ.get("PATH", "")]))
    if exe is None:
        print("lint_imports: lint-imports not found (pip install import-linter: it is in the test extras)",
              file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="servoplan-layers-") as tmp:
        lay_out(root, Path(tmp))
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([tmp, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        cmd = [exe, "--config", str(root / "pyproject.toml"), "--no-cache", "--no-logo"]
        return subprocess.run(cmd, cwd=tmp, env=env, stdin=subprocess.DEVNULL).returncode


if __name__ == "__main__":
    sys.exit(main())
