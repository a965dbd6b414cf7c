"""The zips the build makes: layout, manifest, wheel (bpy-free, plus Blender's own validator)."""

from __future__ import annotations

import ast
import base64
import hashlib
import subprocess
import sys
import sysconfig
import tomllib
import unittest
import zipfile
from pathlib import Path

import harness

EXT_SUFFIX = sysconfig.get_config_var("EXT_SUFFIX")
TAG = f"cp{sys.version_info.major}{sys.version_info.minor}"


def _bl_info_version() -> str:
    tree = ast.parse((harness.ADDON_SOURCE / "moebius_deform" / "__init__.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "bl_info":
            return ".".join(map(str, ast.literal_eval(node.value)["version"]))
    raise AssertionError("no bl_info")


def test_legacy_zip_vendors_the_native_module():
    with zipfile.ZipFile(harness.legacy_zip()) as archive:
        names = set(archive.namelist())
    assert "moebius_deform/__init__.py" in names
    assert "moebius_deform/core.py" in names and "moebius_deform/batch.py" in names
    assert f"moebius_deform/moebius/_native{EXT_SUFFIX}" in names
    assert "moebius_deform/moebius/__init__.py" in names
    assert "moebius_deform/blender_manifest.toml" not in names
    assert not any("__pycache__" in name for name in names)


def test_extension_zip_has_a_valid_manifest_and_its_wheel():
    path = harness.extension_zip()
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
    assert manifest["schema_version"] == "1.0.0"
    assert manifest["id"] == "moebius_deform" and manifest["type"] == "add-on"
    assert manifest["version"] == _bl_info_version()
    assert manifest["blender_version_min"] == "4.2.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert manifest["name"] and manifest["tagline"] and manifest["maintainer"]
    assert len(manifest["platforms"]) == 1
    assert path.name == f"moebius_deform-{manifest['version']}-{manifest['platforms'][0]}.zip"
    if sysconfig.get_platform() == "linux-x86_64":
        assert manifest["platforms"] == ["linux-x64"]
    assert "__init__.py" in names and "moebius" not in {n.split("/")[0] for n in names}
    for wheel in manifest["wheels"]:
        assert wheel.startswith("./wheels/") and wheel[2:] in names


def _wheel() -> tuple[str, zipfile.ZipFile]:
    with zipfile.ZipFile(harness.extension_zip()) as archive:
        (name,) = [n for n in archive.namelist() if n.endswith(".whl")]
        target = harness.temp_dir() / Path(name).name
        target.write_bytes(archive.read(name))
    return target.name, zipfile.ZipFile(target)


def test_wheel_is_tagged_for_this_python_and_its_record_is_right():
    name, wheel = _wheel()
    platform = sysconfig.get_platform().replace("-", "_").replace(".", "_")
    assert name == f"moebius-{_bl_info_version()}-{TAG}-{TAG}-{platform}.whl"
    dist_info = f"moebius-{_bl_info_version()}.dist-info"
    names = set(wheel.namelist())
    assert f"moebius/_native{EXT_SUFFIX}" in names and "moebius/_api.py" in names
    metadata = wheel.read(f"{dist_info}/METADATA").decode()
    assert "Name: moebius\n" in metadata and f"Version: {_bl_info_version()}\n" in metadata
    assert f"Tag: {TAG}-{TAG}-{platform}\n" in wheel.read(f"{dist_info}/WHEEL").decode()
    rows = [line.split(",") for line in wheel.read(f"{dist_info}/RECORD").decode().splitlines()]
    assert {row[0] for row in rows} == names
    for path, digest, size in rows:
        if path.endswith("RECORD"):
            assert digest == size == ""
            continue
        data = wheel.read(path)
        expected = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        assert digest == f"sha256={expected}" and int(size) == len(data), path


def test_blender_validates_the_extension():
    if not harness.have_bpy():
        raise unittest.SkipTest("needs bpy")
    import bpy

    if bpy.app.version < (4, 2, 0):
        raise unittest.SkipTest(f"Blender {bpy.app.version_string} has no extension validator")
    tool = Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core/bl_pkg/cli/blender_ext.py"
    result = subprocess.run(
        [sys.executable, str(tool), "validate", str(harness.extension_zip())],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
