"""Packs the add-on with the built native module into installable zips (run by the build).

    python addon/package.py --python-dir BUILD/python --out BUILD/dist --version 0.1.0

Writes, for the platform and Python of the interpreter running it (the one the module was
built with):
- OUT/moebius_deform.zip: the legacy add-on (Blender 3.4+, Preferences > Add-ons > Install),
  with the `moebius` package vendored as moebius_deform/moebius/;
- OUT/moebius_deform-VERSION-PLATFORM.zip: the extension (Blender 4.2+), with the `moebius`
  package as a wheel under wheels/ named in its blender_manifest.toml.
The zips are reproducible: fixed timestamps and file order.
"""

from __future__ import annotations

import argparse
import ast
import base64
import hashlib
import io
import re
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

ADDON_DIR = Path(__file__).resolve().parent / "moebius_deform"
MANIFEST = "blender_manifest.toml"
PACKAGE = "moebius"
ZIP_DATE = (2020, 1, 1, 0, 0, 0)

_LINUX = {"x86_64": "linux-x64", "aarch64": "linux-arm64"}
_MACOS = {"arm64": "macos-arm64", "x86_64": "macos-x64"}
_WINDOWS = {"win_amd64": "windows-x64", "win_arm64": "windows-arm64"}


class PackageError(Exception):
    pass


def platform_tags() -> tuple[str, str]:
    """(wheel platform tag, Blender extension platform) of this interpreter."""
    wheel = sysconfig.get_platform().replace("-", "_").replace(".", "_")
    arch = wheel.rpartition("_")[2]
    if wheel.startswith("linux_") and wheel[len("linux_") :] in _LINUX:
        return wheel, _LINUX[wheel[len("linux_") :]]
    if wheel.startswith("macosx_") and arch in _MACOS:
        return wheel, _MACOS[arch]
    if wheel in _WINDOWS:
        return wheel, _WINDOWS[wheel]
    raise PackageError(f"no Blender extension platform for the wheel platform {wheel!r}")


def python_tag() -> str:
    return f"cp{sys.version_info.major}{sys.version_info.minor}"


def library_files(python_dir: Path) -> list[Path]:
    """The built `moebius` package: its .py files and the native module for this Python."""
    package_dir = python_dir / PACKAGE
    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    native = sorted(package_dir.glob("_native*"))
    if not any(path.name == f"_native{suffix}" for path in native):
        found = ", ".join(path.name for path in native) or "none"
        raise PackageError(
            f"{package_dir} has no _native{suffix} for this Python {sys.version.split()[0]} "
            f"(found: {found}); run this script with the Python the module was built for"
        )
    return sorted(package_dir.glob("*.py")) + [package_dir / f"_native{suffix}"]


def addon_files() -> list[Path]:
    return sorted(
        path
        for path in ADDON_DIR.rglob("*")
        if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc"
    )


def check_versions(version: str) -> None:
    """The manifest's and bl_info's versions must be the build's."""
    manifest = tomllib.loads((ADDON_DIR / MANIFEST).read_text(encoding="utf-8"))
    if manifest["version"] != version:
        raise PackageError(f"{MANIFEST} has version {manifest['version']}, the build {version}")
    tree = ast.parse((ADDON_DIR / "__init__.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "bl_info":
            bl_version = ".".join(map(str, ast.literal_eval(node.value)["version"]))
            if bl_version != version:
                raise PackageError(f"bl_info has version {bl_version}, the build {version}")
            return
    raise PackageError("__init__.py has no bl_info")


def _add(archive: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, ZIP_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    archive.writestr(info, data)


def _record_hash(data: bytes) -> str:
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=")
    return f"sha256={digest.decode()}"


def build_wheel(files: list[Path], version: str, tag: str) -> tuple[str, bytes]:
    """A wheel of the `moebius` package: (file name, bytes)."""
    dist_info = f"{PACKAGE}-{version}.dist-info"
    major, minor = sys.version_info[:2]
    entries = [(f"{PACKAGE}/{path.name}", path.read_bytes()) for path in files]
    entries.append(
        (
            f"{dist_info}/METADATA",
            (
                "Metadata-Version: 2.1\n"
                f"Name: {PACKAGE}\n"
                f"Version: {version}\n"
                "Summary: Conformal mesh deformation with piecewise Möbius transformations\n"
                f"Requires-Python: =={major}.{minor}.*\n"
                "Requires-Dist: numpy\n"
            ).encode(),
        )
    )
    entries.append(
        (
            f"{dist_info}/WHEEL",
            (
                "Wheel-Version: 1.0\n"
                "Generator: moebius-deform addon/package.py\n"
                "Root-Is-Purelib: false\n"
                f"Tag: {tag}\n"
            ).encode(),
        )
    )
    record = "".join(f"{name},{_record_hash(data)},{len(data)}\n" for name, data in entries)
    entries.append((f"{dist_info}/RECORD", (record + f"{dist_info}/RECORD,,\n").encode()))
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data in entries:
            _add(archive, name, data)
    return f"{PACKAGE}-{version}-{tag}.whl", buffer.getvalue()


def extension_manifest(wheel_name: str, blender_platform: str) -> bytes:
    """The source manifest with `platforms` and `wheels` set for this build."""
    text = (ADDON_DIR / MANIFEST).read_text(encoding="utf-8")
    for field, value in (("platforms", blender_platform), ("wheels", f"./wheels/{wheel_name}")):
        text, count = re.subn(
            rf"^{field} = \[.*\]$", f'{field} = ["{value}"]', text, flags=re.MULTILINE
        )
        if count != 1:
            raise PackageError(f"{MANIFEST} must have one line `{field} = [...]`")
    manifest = tomllib.loads(text)
    if manifest["wheels"] != [f"./wheels/{wheel_name}"]:
        raise PackageError(f"{MANIFEST}: the wheels line did not parse as written")
    return text.encode("utf-8")


def _write_zip(path: Path, entries: list[tuple[str, bytes]]) -> None:
    partial = path.with_name(path.name + ".partial")
    with zipfile.ZipFile(partial, "w") as archive:
        for name, data in entries:
            _add(archive, name, data)
    partial.replace(path)
    print(f"wrote {path}")


def package(python_dir: Path, out_dir: Path, version: str) -> tuple[Path, Path]:
    """Writes both zips; returns (legacy zip, extension zip)."""
    check_versions(version)
    wheel_platform, blender_platform = platform_tags()
    library = library_files(python_dir)
    addon = addon_files()
    relative = [(path.relative_to(ADDON_DIR).as_posix(), path.read_bytes()) for path in addon]
    out_dir.mkdir(parents=True, exist_ok=True)

    legacy = out_dir / "moebius_deform.zip"
    _write_zip(
        legacy,
        [(f"moebius_deform/{name}", data) for name, data in relative if name != MANIFEST]
        + [(f"moebius_deform/{PACKAGE}/{path.name}", path.read_bytes()) for path in library],
    )

    tag = f"{python_tag()}-{python_tag()}-{wheel_platform}"
    wheel_name, wheel = build_wheel(library, version, tag)
    extension = out_dir / f"moebius_deform-{version}-{blender_platform}.zip"
    _write_zip(
        extension,
        [(MANIFEST, extension_manifest(wheel_name, blender_platform))]
        + [(name, data) for name, data in relative if name != MANIFEST]
        + [(f"wheels/{wheel_name}", wheel)],
    )
    return legacy, extension


def main(argv: list[str] | None = None) -> int:
    arguments = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    arguments.add_argument("--python-dir", type=Path, required=True, help="BUILD/python")
    arguments.add_argument("--out", type=Path, required=True, help="output folder")
    arguments.add_argument("--version", required=True, help="the build's version")
    args = arguments.parse_args(argv)
    try:
        package(args.python_dir, args.out, args.version)
    except PackageError as exc:
        print(f"package.py: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
