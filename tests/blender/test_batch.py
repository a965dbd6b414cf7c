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


def test_batch_refuses_arguments_outside_the_settings_ranges():
    # Blender clamps a setting assigned out of its range; batch.py says so and saves nothing.
    batch = _batch_module()
    out = harness.temp_dir() / "out_of_range.blend"
    deform = ["deform", "--object", "Gingerbread", "--pins", PINS, "--key", "Wave"]
    interpolate = ["interpolate", "--object", "Strip", "--from", "PoseA", "--to", "PoseB"]
    cases = [
        ("gingerbread.blend", "Gingerbread", [*deform, "--alpha-inv", "-5"], "--alpha-inv"),
        ("gingerbread.blend", "Gingerbread", [*deform, "--rings", "0"], "--rings must be"),
        ("gingerbread.blend", "Gingerbread", [*deform, "--max-iters", "0"], "--max-iters"),
        ("poses.blend", "Strip", [*interpolate, "--steps", "0"], "--steps must be between 1"),
        ("poses.blend", "Strip", [*interpolate, "--steps", "4", "--t0", "nan"], "--t0"),
        ("poses.blend", "Strip", [*interpolate, "--steps", "10" * 200], "--steps must be between"),
        (
            "gingerbread.blend",
            "Gingerbread",
            [*deform, "--max-iters", "3000000000"],
            "at most 2147483647",
        ),
    ]
    for sample, name, arguments, fragment in cases:
        harness.open_sample(sample, name)
        errors = []
        with harness.patched(sys, "stderr", type("Err", (), {"write": errors.append})()):
            assert batch.main([*arguments, "--save", str(out)]) == 1, arguments
        assert fragment in "".join(errors), (fragment, errors)
        assert not out.exists()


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


def _stretched_scene() -> Path:
    """gingerbread.blend with a non-conformal shape key `Stretch` (the Basis scaled in x)."""
    obj = harness.open_sample("gingerbread.blend", "Gingerbread")
    block = obj.shape_key_add(name="Stretch", from_mix=False)
    harness.set_co(block.data, harness.key_co(obj, "Basis") * [1.5, 1.0, 1.0])
    path = harness.temp_dir() / "stretched.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_batch_project_from_the_checkout():
    scene = _stretched_scene()
    out = harness.temp_dir() / "projected.blend"
    done = _run(
        str(scene), "project", "--object", "Gingerbread", "--key", "Stretch", "--mode", "amap",
        "--weight", "2", "--pins", "Head,LeftHand:5", "--save", str(out),
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    bpy.ops.wm.open_mainfile(filepath=str(scene))
    stretch = harness.key_co(bpy.data.objects["Gingerbread"], "Stretch")
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = harness.activate(bpy.data.objects["Gingerbread"])
    settings = obj.moebius
    assert settings.conformal_mode == "AMAP" and settings.conformal_weight == 2.0
    groups = settings.pin_groups
    assert [g.name for g in groups] == ["Head", "LeftHand"]
    assert groups["Head"].hard and not groups["LeftHand"].hard
    assert groups["LeftHand"].weight == 5.0
    keys = obj.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", "Wave", "Stretch", "Stretch Conformal"]
    assert np.array_equal(harness.key_co(obj, "Stretch"), stretch)
    result = harness.key_co(obj, "Stretch Conformal")
    faces = harness.faces_of(obj)
    basis = harness.key_co(obj, "Basis")
    measures = harness.library().measure(basis, result, faces)
    before = harness.library().measure(basis, stretch, faces)
    assert measures["quasiconformal_max"] < before["quasiconformal_max"]
    head = harness.core().pinned_vertices(
        harness.addon().blender_data.group_memberships(obj, ["Head"])
    )
    assert np.abs(result[head] - stretch[head]).max() < F32


def test_batch_project_in_process_and_its_errors():
    batch = _batch_module()
    scene = _stretched_scene()
    out = harness.temp_dir() / "in_process.blend"
    arguments = ["project", "--object", "Gingerbread", "--key", "Stretch"]
    cases = [
        (["--key", "Nope"], "'Nope' to conformalize does not exist"),
        (["--key", "Basis"], "is the Basis"),
        (["--weight", "0"], "--weight must be a positive number"),
        (["--weight", "nan"], "--weight must be a positive number"),
        (["--pins", "Head:-1"], "the weight of 'Head' must be a positive number"),
        (["--pins", "Head,Tail"], "'Tail'"),
        (["--mode", "iap", "--dim", "3d"], "planar"),
        (["--mode", "mc", "--max-iters", "1"], "did not converge"),
    ]
    for extra, fragment in cases:
        bpy.ops.wm.open_mainfile(filepath=str(scene))
        errors = []
        with harness.patched(sys, "stderr", type("Err", (), {"write": errors.append})()):
            assert batch.main([*arguments, *extra, "--save", str(out)]) == 1, extra
        assert fragment in "".join(errors), (fragment, errors)
        assert not out.exists()
    bpy.ops.wm.open_mainfile(filepath=str(scene))
    assert batch.main([*arguments, "--no-pins", "--save", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = bpy.data.objects["Gingerbread"]
    assert not obj.moebius.conformal_use_pins
    assert "Stretch Conformal" in obj.data.shape_keys.key_blocks
    # The saved pin groups are kept when --pins is not given.
    assert len(obj.moebius.pin_groups) == 5
    bpy.ops.wm.open_mainfile(filepath=str(scene))
    assert batch.main([*arguments, "--mode", "mc", "--no-pins", "--save", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = harness.activate(bpy.data.objects["Gingerbread"])
    result = harness.key_co(obj, "Stretch Conformal")
    basis = harness.key_co(obj, "Basis")
    assert harness.library().measure(basis, result, harness.faces_of(obj))["mc_max"] < 1e-4


def test_batch_deform_takes_soft_pin_groups():
    batch = _batch_module()
    out = harness.temp_dir() / "soft.blend"
    harness.open_sample("gingerbread.blend", "Gingerbread")
    pins = "Head:0.5,LeftHand:hard,RightHand,LeftFoot,RightFoot"
    arguments = ["deform", "--object", "Gingerbread", "--pins", pins, "--key", "Wave"]
    assert batch.main([*arguments, "--save", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    groups = bpy.data.objects["Gingerbread"].moebius.pin_groups
    assert [g.name for g in groups] == list(PINS.split(","))
    assert [g.hard for g in groups] == [False, True, True, True, True]
    assert groups["Head"].weight == 0.5
