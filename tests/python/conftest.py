"""pytest setup: import the `moebius` package from a CMake build tree.

The build directory is $MOEBIUS_BUILD_DIR, else <repo>/build; its python/ folder holds the
assembled package (the .py files and the _native extension).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BUILD_DIR = Path(os.environ.get("MOEBIUS_BUILD_DIR", REPO / "build")).resolve()
PYTHON_DIR = BUILD_DIR / "python"
SHARED_DIR = (REPO / ".." / "shared").resolve()

# First on the path, so the build's package wins over anything installed.
sys.path.insert(0, str(PYTHON_DIR))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The project's shared/ folder (meshes and cases), next to the repository."""
    if not SHARED_DIR.is_dir():
        pytest.skip("../shared not found")
    return SHARED_DIR


@pytest.fixture(scope="session")
def cli_path() -> Path:
    """The command-line tool of the build ($MOEBIUS_CLI, else <build>/bin/moebius)."""
    path = Path(os.environ.get("MOEBIUS_CLI", BUILD_DIR / "bin" / "moebius"))
    if not path.is_file():
        pytest.skip(f"moebius CLI not found at {path}")
    return path
