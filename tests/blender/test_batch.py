"""batch.py end to end: a fresh process run from the checkout with nothing installed (Blender
itself, or Python with bpy opening the file first), and its entry point in-process."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import bpy
import harness
import numpy as np
from harness import F32

BATCH = harness.ADDON_SOURCE / "moebius_deform" / "batch.py"
PINS = "Head,LeftHand,RightHand,LeftFoot,RightFoot"


# What `blender -b SCENE -P batch.py -- ARGS` does, for bpy as a Python module.
_BPY_DRIVER = """
import runpy, sys
import bpy
scene, batch = sys.argv[1:3]
bpy.ops.wm.open_mainfile(filepath=scene)
sys.argv = [batch, "--", *sys.argv[3:]]
runpy.run_path(batch, run_name="__main__")
"""


def _run(sample: str, *arguments: str) -> subprocess.CompletedProcess:
    """batch.py in a fresh process with empty user folders, so only the checkout is used."""
    user = harness.temp_dir()
    env = dict(
        os.environ,
        MOEBIUS_BUILD_DIR=str(harness.BUILD_DIR),
        BLENDER_USER_SCRIPTS=str(user / "scripts"),
        BLENDER_USER_CONFIG=str(user / "config"),
        BLENDER_USER_RESOURCES=str(user),
    )
    scene = str(harness.SAMPLES / sample)
    binary = bpy.app.binary_path
    if binary and "python" not in Path(binary).name:
        command = [binary, "-b", "--factory-startup", scene, "--python-exit-code", "1"]
        command += ["-P", str(BATCH), "--", *arguments]
    else:
        command = [sys.executable, "-c", _BPY_DRIVER, scene, str(BATCH), *arguments]
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)


def _check_deformed(path: Path, key: str = "Wave") -> None:
    sample = harness.open_sample("gingerbread.blend", "Gingerbread")
    basis, targets = harness.key_co(sample, "Basis"), harness.key_co(sample, key)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    obj = harness.activate(bpy.data.objects["Gingerbread"])
    pins = harness.pins_of(obj)
    result = harness.key_co(obj, key)
    assert np.array_equal(harness.key_co(obj, "Basis"), basis)
    assert np.abs(result[pins] - targets[pins]).max() < F32
    assert np.abs(result - targets).max() > 0.01


def test_batch_deform_from_the_checkout():
    out = harness.temp_dir() / "out.blend"
    done = _run(
        "gingerbread.blend",
        "deform",
        "--object",
        "Gingerbread",
        "--pins",
        PINS,
        "--key",
        "Wave",
        "--mode",
        "mc",
        "--alpha-inv",
        "0.2",
        "--save",
        str(out),
    )
    assert done.returncode == 0, done.stdout + done.stderr
    _check_deformed(out)
    settings = bpy.data.objects["Gingerbread"].moebius
    assert settings.mode == "MC" and settings.inversion == "CUSTOM"
    assert abs(settings.alpha_inv - 0.2) < 1e-6


def test_batch_bad_input_exits_non_zero_with_the_message():
    out = harness.temp_dir() / "out.blend"
    cases = [
        (["--object", "Nope", "--pins", PINS, "--key", "Wave"], "no mesh object 'Nope'"),
        (["--object", "Gingerbread", "--pins", "Head,Tail", "--key", "Wave"], "'Tail'"),
        (["--object", "Gingerbread", "--pins", PINS, "--key", "Basis"], "is the Basis"),
        (
            [
                "--object",
                "Gingerbread",
                "--pins",
                PINS,
                "--key",
                "Wave",
                "--max-iters",
                "1",
                "--mode",
                "mc",
            ],
            "did not converge",
        ),
    ]
    for arguments, fragment in cases:
        done = _run("gingerbread.blend", "deform", *arguments, "--save", str(out))
        assert done.returncode == 1, (arguments, done.returncode, done.stderr)
        error = [line for line in done.stderr.splitlines() if line.startswith("batch.py: error: ")]
        assert len(error) == 1 and fragment in error[0], (fragment, done.stderr)
        assert not out.exists()
    done = _run("poses.blend", "interpolate", "--object", "Strip", "--steps", "x")
    assert done.returncode == 2 and "--steps" in done.stderr


def test_batch_interpolate_from_the_checkout():
    out = harness.temp_dir() / "poses.blend"
    done = _run(
        "poses.blend",
        "interpolate",
        "--object",
        "Strip",
        "--from",
        "PoseA",
        "--to",
        "PoseB",
        "--steps",
        "4",
        "--frames",
        "1:17",
        "--save",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = bpy.data.objects["Strip"]
    keys = obj.data.shape_keys.key_blocks
    names = [k.name for k in keys if harness.core().is_inbetween(k.name, "PoseA", "PoseB")]
    assert len(names) == 5
    # Steps 0 and 4 of t 0..1 are the end poses; the middle one matches the library.
    assert np.abs(harness.key_co(obj, names[0]) - harness.key_co(obj, "PoseA")).max() < F32 * 5
    assert np.abs(harness.key_co(obj, names[4]) - harness.key_co(obj, "PoseB")).max() < F32 * 5
    faces = harness.faces_of(harness.activate(obj))
    expected = harness.library().interpolate(
        harness.key_co(obj, "PoseA"), harness.key_co(obj, "PoseB"), faces, 0.5
    )
    assert np.abs(harness.key_co(obj, names[2]) - expected.vertices).max() < F32 * 5


def _batch_module():
    return importlib.import_module(harness.addon().__name__ + ".batch")


def test_batch_entry_point_in_process():
    batch = _batch_module()
    out = harness.temp_dir() / "in_process.blend"
    harness.open_sample("gingerbread.blend", "Gingerbread")
    arguments = ["deform", "--object", "Gingerbread", "--pins", PINS, "--key", "Wave"]
    assert batch.main([*arguments, "--mode", "iap", "--save", str(out)]) == 0
    _check_deformed(out)
    harness.open_sample("gingerbread.blend", "Gingerbread")
    missing = harness.temp_dir() / "missing" / "x.blend"
    assert batch.main([*arguments, "--save", str(missing)]) == 1
    assert (
        batch.main(
            ["deform", "--object", "Nope", "--pins", PINS, "--key", "Wave", "--save", str(out)]
        )
        == 1
    )


def test_batch_interpolate_in_process_with_a_stand_in():
    batch = _batch_module()
    core = harness.core()
    out = harness.temp_dir() / "interpolated.blend"
    harness.open_sample("poses.blend", "Strip")
    arguments = ["interpolate", "--object", "Strip", "--from", "PoseA", "--to", "PoseB"]
    arguments += ["--steps", "4", "--t0", "-0.25", "--t1", "1.25", "--frames", "1:17"]
    assert batch.main([*arguments, "--frames", "1-17", "--save", str(out)]) == 1
    with harness.patched(core, "library_interpolator", harness.stand_in):
        assert batch.main([*arguments, "--mc", "--save", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = bpy.data.objects["Strip"]
    settings = obj.moebius
    assert (settings.interp_steps, settings.interp_frame_start, settings.interp_frame_end) == (
        4,
        1,
        17,
    )
    assert settings.interp_exact_mc and settings.interp_t0 == -0.25
    names = [
        k.name
        for k in obj.data.shape_keys.key_blocks
        if core.is_inbetween(k.name, "PoseA", "PoseB")
    ]
    assert len(names) == 5
    bpy.context.scene.frame_set(9)
    expected = harness.linear_blend(
        harness.key_co(obj, "PoseA"), harness.key_co(obj, "PoseB"), None, 0.5, True
    )
    assert np.abs(harness.evaluated_co(obj) - expected).max() < F32 * 5
