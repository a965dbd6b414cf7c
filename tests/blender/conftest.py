"""pytest setup for the add-on tests in PyPI's bpy (and the bpy-free ones in plain Python).

Blender's user folders go to a fresh temporary folder unless $BLENDER_USER_RESOURCES is set, so
installing the extension never touches the user's own Blender. Without bpy only the bpy-free
modules are collected.
"""

from __future__ import annotations

import os
import tempfile

if "BLENDER_USER_RESOURCES" not in os.environ:
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="moebius-bpy-user-")

import harness  # noqa: E402

_NEED_BPY = ["test_addon.py", "test_batch.py", "test_robustness_addon.py"]
collect_ignore = [] if harness.have_bpy() else _NEED_BPY


def pytest_sessionstart(session):
    if harness.have_bpy():
        harness.install_addon()
