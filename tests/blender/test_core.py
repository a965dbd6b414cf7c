"""The add-on's bpy-free core: runs in Blender, in bpy and in plain Python."""

from __future__ import annotations

import harness
import numpy as np

core = harness.core()
moebius = core.moebius


def _raised(error, function, *args, **kwargs):
    """The `error` that function(*args, **kwargs) raises."""
    try:
        function(*args, **kwargs)
    except error as exc:
        return exc
    raise AssertionError(f"{function.__name__} did not raise {error.__name__}")


def _raises(error, function, *args, fragment="", **kwargs):
    message = str(_raised(error, function, *args, **kwargs))
    assert fragment in message, (fragment, message)


def test_polygons_follow_loop_starts():
    loops = np.array([0, 1, 2, 3, 2, 1, 9, 9])
    faces = core.polygons(loops, [0, 3], [3, 3])
    assert faces.indices.tolist() == [0, 1, 2, 3, 2, 1]
    assert faces.offsets.tolist() == [0, 3, 6]
    shuffled = core.polygons(np.array([3, 2, 1, 0, 1, 2, 4]), [3, 0], [4, 3])
    assert shuffled.indices.tolist() == [0, 1, 2, 4, 3, 2, 1]
    assert shuffled.offsets.tolist() == [0, 4, 7]


def test_pinned_vertices_use_the_weight_threshold():
    pins = core.pinned_vertices({"A": ([4, 1, 7], [1.0, 0.49, 0.5]), "B": ([4, 2], [0.9, 0.2])})
    assert pins.tolist() == [4, 7]
    _raises(core.AddonError, core.pinned_vertices, {}, fragment="no pin groups")
    _raises(
        core.AddonError,
        core.pinned_vertices,
        {"Low": ([0, 1], [0.1, 0.3])},
        fragment="no pinned vertices",
    )


def test_ring_mask_grows_by_edge_rings():
    vertices, faces = moebius.generate.quad_grid(6, 1)
    flat = core.polygons(np.asarray(faces).ravel(), np.arange(6) * 4, np.full(6, 4))
    mask = core.ring_mask(len(vertices), flat, [0], 0)
    assert np.flatnonzero(mask).tolist() == [0]
    one = core.ring_mask(len(vertices), flat, [0], 1)
    assert np.flatnonzero(one).tolist() == [0, 1, 7]
    two = core.ring_mask(len(vertices), flat, [0], 2)
    assert np.flatnonzero(two).tolist() == [0, 1, 2, 7, 8]
    assert np.flatnonzero(core.ring_mask(len(vertices), flat, [13], 1)).tolist() == [6, 12, 13]
    assert core.ring_mask(len(vertices), flat, [0], 100).all()


def test_solve_maps_the_setting_names():
    vertices, faces = moebius.generate.triangle_grid(6, 6)
    pins = np.array([0, 48])
    targets = vertices[pins] + [[0.0, 0.0, 0.0], [0.3, 0.2, 0.0]]
    seen = []
    result = core.solve(vertices, faces, pins, targets, mode="MC", progress=seen.append)
    assert result.mode == "mc" and result.dimension == "2d"
    assert seen and seen[-1]["iteration"] == result.iterations
    assert np.allclose(result.vertices[pins], targets, atol=1e-9)
    assert moebius.measure(vertices, result.vertices, faces)["mc_max"] < 1e-7
    _raises(
        moebius.ConvergenceError,
        core.solve,
        vertices,
        faces,
        pins,
        targets,
        mode="MC",
        max_iters=1,
    )


def test_solve_region_is_passed_through_or_reported():
    vertices, faces = moebius.generate.triangle_grid(4, 4)
    pins = np.array([0, 24])
    if core.region_supported():
        moved = vertices[pins] + [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]
        result = core.solve(vertices, faces, pins, moved, rings=1)
        assert np.allclose(result.vertices[pins], moved)
        flat = core.polygons(
            np.asarray(faces).ravel(), np.arange(len(faces)) * 3, np.full(len(faces), 3)
        )
        outside = ~core.ring_mask(len(vertices), flat, pins, 1)
        assert np.array_equal(result.vertices[outside], vertices[outside])
    else:
        _raises(
            core.AddonError,
            core.solve,
            vertices,
            faces,
            pins,
            vertices[pins],
            rings=2,
            fragment="not supported by this build",
        )


def test_analysis_of_a_similarity_is_zero_and_of_a_shear_is_not():
    vertices, faces = moebius.generate.triangle_grid(4, 4)
    similar = core.analyze(vertices, 2.0 * vertices + 1.0, faces)
    assert similar.quasiconformal.shape == (len(faces),)
    assert similar.mc_error.shape == similar.iap_error.shape == (len(vertices),)
    assert np.abs(similar.quasiconformal).max() < 1e-9
    assert similar.mc_error.max() < 1e-9 and similar.iap_error.max() < 1e-9
    sheared = vertices.copy()
    sheared[:, 0] += 0.5 * sheared[:, 1]
    shear = core.analyze(vertices, sheared, faces)
    assert shear.quasiconformal.min() > 0.1 and shear.mc_error.max() > 0.01


def test_edge_values_go_to_the_vertex_maximum():
    result = core.edge_max_to_vertices(4, np.array([[0, 1], [1, 2]]), np.array([0.5, 0.25]))
    assert result.tolist() == [0.5, 0.5, 0.25, 0.0]


def test_face_values_repeat_over_corners():
    faces = moebius.Polygons(np.arange(7), np.array([0, 3, 7]))
    assert core.face_to_corners(np.array([1.0, 2.0]), faces).tolist() == [1, 1, 1, 2, 2, 2, 2]


def test_heat_colors_span_blue_to_red():
    colors = core.heat_colors(np.array([0.0, 0.05, 0.1, 5.0, np.nan]), 0.1)
    assert colors.shape == (5, 4) and colors.dtype == np.float32
    assert np.all(colors[:, 3] == 1)
    assert colors[0, 2] > colors[0, 0] and colors[2, 0] > colors[2, 2]
    assert np.array_equal(colors[2], colors[3]) and np.array_equal(colors[2], colors[4])
    _raises(core.AddonError, core.heat_colors, np.zeros(1), 0.0, fragment="full-scale")


def _bent_pair():
    """A planar grid and its image under a Möbius map: a pair related face by face."""
    vertices, faces = moebius.generate.triangle_grid(6, 3, 2.0, 1.0)
    z = vertices[:, 0] + 1j * vertices[:, 1]
    w = (z + 0.2j) / (0.15j * z + 1.0)
    return vertices, np.column_stack([w.real, w.imag, np.zeros(len(w))]), faces


def test_library_interpolator_reproduces_the_poses():
    vertices, moved, faces = _bent_pair()
    interpolate = core.library_interpolator()
    scale = float(np.ptp(vertices, axis=0).max())
    for exact_mc in (False, True):
        assert np.abs(interpolate(vertices, moved, faces, 0.0, exact_mc) - vertices).max() < (
            1e-8 * scale
        )
        assert np.abs(interpolate(vertices, moved, faces, 1.0, exact_mc) - moved).max() < (
            1e-8 * scale
        )
    assert np.allclose(interpolate(vertices, vertices, faces, 0.5, False), vertices)
    middle = interpolate(vertices, moved, faces, 0.5, False)
    assert middle.shape == vertices.shape and np.isfinite(middle).all()


def test_library_interpolator_takes_the_solver_settings():
    vertices, moved, faces = _bent_pair()
    interpolate = core.library_interpolator(dimension="SURFACE", max_iters=50, tolerance=1e-9)
    assert (interpolate.dimension, interpolate.max_iters, interpolate.tolerance) == (
        "SURFACE",
        50,
        1e-9,
    )
    planar = core.library_interpolator(dimension="PLANAR")(vertices, moved, faces, 0.5, False)
    assert np.abs(planar[:, 2]).max() == 0.0
    lifted = vertices + [0.0, 0.0, 0.0]
    lifted[:, 2] = 0.1 * lifted[:, 0] ** 2
    _raises(
        moebius.MoebiusError,
        core.library_interpolator(dimension="PLANAR"),
        lifted,
        moved,
        faces,
        0.5,
        False,
    )


def test_inbetween_shapes_extract_once_for_the_plan():
    vertices, moved, faces = _bent_pair()
    made = []
    original = moebius.Interpolator

    def counting(*args, **kwargs):
        made.append(args)
        return original(*args, **kwargs)

    plan = core.sample_plan(4, -0.5, 1.5, 1, 9)
    progress = []
    with harness.patched(moebius, "Interpolator", counting):
        shapes = core.inbetween_shapes(
            vertices, moved, faces, plan, False, core.library_interpolator(), progress.append
        )
    assert len(made) == 1 and progress == [1, 2, 3, 4, 5]
    scale = float(np.ptp(vertices, axis=0).max())
    assert np.abs(shapes[1] - vertices).max() < 1e-8 * scale
    assert np.abs(shapes[3] - moved).max() < 1e-8 * scale
    assert all(np.isfinite(shape).all() for shape in shapes)
    expected = original(vertices, moved, faces)
    for shape, sample in zip(shapes, plan, strict=True):
        assert np.array_equal(shape, expected(sample.t))


def test_library_interpolator_reports_incompatible_poses():
    vertices, moved, faces = _bent_pair()
    collapsed = moved.copy()
    collapsed[list(np.asarray(faces)[0])] = collapsed[np.asarray(faces)[0][0]]
    _raises(
        moebius.InvalidMeshError,
        core.library_interpolator(),
        vertices,
        collapsed,
        faces,
        0.5,
        False,
    )
    _raises(
        moebius.InvalidMeshError,
        core.library_interpolator(),
        vertices,
        moved[:-1],
        faces,
        0.5,
        False,
    )


def test_sample_plan_spaces_t_and_frames():
    plan = core.sample_plan(4, -0.5, 1.5, 1, 9)
    assert [s.index for s in plan] == [0, 1, 2, 3, 4]
    assert [s.t for s in plan] == [-0.5, 0.0, 0.5, 1.0, 1.5]
    assert [s.frame for s in plan] == [1, 3, 5, 7, 9]
    _raises(core.AddonError, core.sample_plan, 0, 0, 1, 1, 9, fragment="steps")
    _raises(core.AddonError, core.sample_plan, 1000, 0, 1, 1, 9, fragment="steps")
    _raises(core.AddonError, core.sample_plan, 2, 1, 1, 1, 9, fragment="t range")
    _raises(core.AddonError, core.sample_plan, 2, 0, 1, 9, 9, fragment="frame range")
    # Keyframes closer than 0.01 frames merge in Blender: such a plan is refused.
    _raises(core.AddonError, core.sample_plan, 200, 0, 1, 1, 2, fragment="closer than")
    assert len(core.sample_plan(50, 0, 1, 1, 2)) == 51


def test_inbetween_shapes_use_the_given_interpolation():
    vertices, faces = moebius.generate.triangle_grid(2, 2)
    moved = vertices + [1.0, 0.0, 0.0]
    plan = core.sample_plan(2, 0.0, 2.0, 1, 3)
    shapes = core.inbetween_shapes(vertices, moved, faces, plan, False, harness.linear_blend)
    assert [float(shape[0, 0] - vertices[0, 0]) for shape in shapes] == [0.0, 1.0, 2.0]


def _played_weights(points, frame):
    """What Blender plays: linear between keyframes, constant outside."""
    frames, values = zip(*points, strict=True)
    return float(np.interp(frame, frames, values))


def test_keyframes_play_one_sample_at_its_frame_and_blend_between():
    plan = core.sample_plan(3, 0.0, 1.0, 10, 40)
    points = core.keyframes(plan)
    assert points[0] == [(10, 1.0), (20, 0.0)]
    assert points[1] == [(10, 0.0), (20, 1.0), (30, 0.0)]
    assert points[3] == [(30, 0.0), (40, 1.0)]
    for frame in (0, 10, 14, 20, 27.5, 40, 60):
        weights = np.array([_played_weights(p, frame) for p in points])
        assert abs(weights.sum() - 1.0) < 1e-12
        t = float(weights @ [s.t for s in plan])
        assert abs(t - np.clip((frame - 10) / 30, 0, 1)) < 1e-12
    for sample in plan:
        weights = [_played_weights(p, sample.frame) for p in points]
        assert weights == [1.0 if j == sample.index else 0.0 for j in range(len(plan))]


def test_shape_distortion_warning_only_for_non_similar_transforms():
    def matrix(linear):
        full = np.eye(4)
        full[:3, :3] = linear
        full[:3, 3] = [1.0, -2.0, 3.0]
        return full

    c, s = np.cos(0.7), np.sin(0.7)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    assert core.shape_distortion_warning(np.eye(4)) is None
    assert core.shape_distortion_warning(matrix(2.5 * rotation)) is None
    assert core.shape_distortion_warning(matrix(-rotation)) is None  # a mirror is conformal

    def unread():
        raise AssertionError("the shapes are read only for a transform that is no similarity")

    assert core.shape_distortion_warning(matrix(2.5 * rotation), unread) is None
    for linear in (np.diag([3.0, 1.0, 1.0]), rotation @ np.diag([1.0, 1.0, 1.01])):
        assert "scale is not uniform" in core.shape_distortion_warning(matrix(linear))
    # A planar mesh: only its plane's transform counts (z scaled alone changes nothing there).
    flat = np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 2.0], [0.0, 1.0, 2.0], [1.0, 1.0, 2.0]])
    assert core.shape_distortion_warning(matrix(np.diag([2.0, 2.0, 1.0])), lambda: flat) is None
    assert core.shape_distortion_warning(matrix(np.diag([2.0, 1.0, 1.0])), lambda: flat) is not None
    tilted = flat @ rotation.T @ np.array([[1.0, 0, 0], [0, 0.6, -0.8], [0, 0.8, 0.6]])
    assert (
        core.shape_distortion_warning(matrix(np.diag([2.0, 2.0, 1.0])), lambda: tilted) is not None
    )


def test_merged_keyframes_play_one_timeline_across_pairs():
    # A -> B keyed over frames 1..9 (own frames 1, 3, 5, 7, 9), then other pairs.
    earlier = {f"A>B {j:03d}": 1.0 + 2 * j for j in range(5)}
    cases = [
        # A chain B -> C from frame 9: it takes frame 9, A>B 004 drops out.
        (core.sample_plan(2, 0.0, 1.0, 9, 17), {"A>B 004"}),
        # Overlapping 5..13: A>B 002..004 drop out.
        (core.sample_plan(2, 0.0, 1.0, 5, 13), {"A>B 002", "A>B 003", "A>B 004"}),
        # Inside 4..6: A>B 002 drops out; A -> B resumes after frame 6.
        (core.sample_plan(1, 0.0, 1.0, 4, 6), {"A>B 002"}),
    ]
    for plan, dropped in cases:
        points, others = core.merged_keyframes(plan, earlier)
        assert {name for name, keys in others.items() if not keys} == dropped
        curves = points + [keys for keys in others.values() if keys]
        for frame in np.arange(-2.0, 20.0, 0.25):
            weights = np.array([_played_weights(keys, frame) for keys in curves])
            assert abs(weights.sum() - 1.0) < 1e-12, (frame, weights)
            assert np.count_nonzero(weights) <= 2
        for sample, keys in zip(plan, points, strict=True):
            assert _played_weights(keys, sample.frame) == 1.0
    assert core.merged_keyframes(plan, {})[0] == core.keyframes(plan)
    # Two earlier pairs on the same frames keep adding up, and make room the same way.
    both = {**earlier, **{f"C>D {j:03d}": 1.0 + 2 * j for j in range(5)}}
    plan = core.sample_plan(2, 0.0, 1.0, 40, 48)
    others = core.merged_keyframes(plan, both)[1]
    assert all(others[f"A>B {j:03d}"] == others[f"C>D {j:03d}"] != [] for j in range(5))
    assert others["A>B 001"] == [(1.0, 0.0), (3.0, 1.0), (5.0, 0.0)]
    assert others["A>B 004"] == [(7.0, 0.0), (9.0, 1.0), (40.0, 0.0)]
    assert core.looks_like_inbetween("A>B 004") and core.looks_like_inbetween(
        core.inbetween_name("x" * 40, "y" * 40, 3)
    )
    assert not core.looks_like_inbetween("Blink") and not core.looks_like_inbetween("Blink 001")


def test_inbetween_names_fit_and_are_recognised():
    name = core.inbetween_name("PoseA", "PoseB", 7)
    assert name == "PoseA>PoseB 007"
    assert core.is_inbetween(name, "PoseA", "PoseB")
    assert not core.is_inbetween(name, "PoseA", "PoseC")
    assert not core.is_inbetween("PoseA>PoseB 7", "PoseA", "PoseB")
    long_name = core.inbetween_name("Ä" * 40, "B" * 40, 999)
    assert len(long_name.encode()) <= 63 and core.is_inbetween(long_name, "Ä" * 40, "B" * 40)
    # Long pairs that differ only beyond the cut keep apart.
    smile, frown = "Character_Smile_Left_Corrective", "Character_Frown_Right_Corrective"
    first, second = (core.inbetween_name(smile, f"{frown}_{i}", 0) for i in (1, 2))
    assert first != second and max(len(first.encode()), len(second.encode())) <= 63
    assert core.is_inbetween(first, smile, f"{frown}_1")
    assert not core.is_inbetween(first, smile, f"{frown}_2")


def test_pin_set_takes_the_strongest_weight_of_a_vertex():
    memberships = {
        "Hard": ([4, 1, 7], [1.0, 0.49, 0.5]),
        "Soft": ([4, 2, 3], [0.9, 0.6, 0.5]),
        "Softer": ([2, 3, 9], [1.0, 1.0, 0.1]),
    }
    pins, weights = core.pin_set(memberships, {"Soft": 2.0, "Softer": 0.5})
    assert pins.tolist() == [2, 3, 4, 7]
    assert weights.tolist() == [2.0, 2.0, core.HARD, core.HARD]
    # Groups without a weight are hard, as are all of them without weights.
    assert np.isinf(core.pin_set(memberships)[1]).all()
    assert core.pin_set(memberships, {"Hard": 3.0})[1].tolist() == [core.HARD] * 3 + [3.0]
    _raises(core.AddonError, core.pin_set, memberships, {"Soft": 0.0}, fragment="'Soft'")
    _raises(core.AddonError, core.pin_set, memberships, {"Soft": float("nan")}, fragment="Soft")
    empty = core.pin_set({}, required=False)
    assert empty[0].dtype == np.int64 and empty[0].size == 0 and empty[1].size == 0
    low = core.pin_set({"Low": ([0], [0.1])}, required=False)
    assert low[0].size == 0 and low[1].size == 0
    _raises(core.AddonError, core.pin_set, {}, fragment="no pin groups")


def test_solve_passes_soft_weights():
    vertices, faces = moebius.generate.triangle_grid(6, 6)
    pins = np.array([0, 6, 48])
    targets = vertices[pins] + [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, 0.2, 0.0]]
    hard = core.solve(vertices, faces, pins, targets, pin_weights=np.full(3, core.HARD))
    assert np.array_equal(hard.vertices, core.solve(vertices, faces, pins, targets).vertices)
    soft = core.solve(vertices, faces, pins, targets, pin_weights=np.array([core.HARD] * 2 + [1]))
    assert soft.max_pin_error < 1e-9 and soft.max_soft_pin_error > 1e-3
    assert np.linalg.norm(soft.vertices[48] - targets[2]) == soft.max_soft_pin_error


def test_conformalize_projects_onto_the_conformal_shapes():
    vertices, faces = moebius.generate.uv_sphere(8, 12)
    stretched = vertices * [1.5, 1.0, 1.0]
    result = core.conformalize(vertices, stretched, faces, mode="MC")
    assert result.mode == "mc" and result.dimension == "3d"
    assert moebius.measure(vertices, result.vertices, faces)["mc_max"] < 1e-7
    held = core.conformalize(
        vertices, stretched, faces, [0, 5], [core.HARD, 10.0], mode="AMAP", weight=2.0
    )
    assert np.array_equal(held.vertices[0], stretched[0])
    assert 0 < held.max_soft_pin_error
    _raises(moebius.InvalidArgumentError, core.conformalize, vertices, stretched, faces, weight=0)
    _raises(moebius.InvalidMeshError, core.conformalize, vertices, stretched[:-1], faces)


def test_conformal_name_fits_blender_names():
    assert core.conformal_name("Sculpt") == "Sculpt Conformal"
    long = core.conformal_name("ä" * 40)
    assert long.endswith(" Conformal") and len(long.encode()) <= 59


# --- Drag Pins ---------------------------------------------------------------------------------


def _extent(points):
    return float(np.linalg.norm(np.ptp(points, axis=0)))


def _drag_grid():
    vertices, faces = moebius.generate.triangle_grid(8, 8)
    count = len(vertices)
    return vertices, faces, np.array([0, 8, count - 9, count - 1])


def test_drag_handles_take_the_selection_or_the_active_group():
    pins = np.array([1, 4, 7, 9])
    assert core.drag_handles(pins, [0, 4, 9, 12], [1, 7]).tolist() == [4, 9]
    assert core.drag_handles(pins, [0, 4], [1, 7], prefer_selection=False).tolist() == [1, 7]
    assert core.drag_handles(pins, [0, 2], [1, 7]).tolist() == [1, 7]
    assert core.drag_handles(pins, [4], None, prefer_selection=False).tolist() == [4]
    _raises(core.AddonError, core.drag_handles, pins, [0, 2], [3], fragment="nothing to drag")
    _raises(core.AddonError, core.drag_handles, pins, [], None, fragment="select pinned")


def test_world_to_local_inverts_the_object_matrix():
    matrix = np.array([[0, -2, 0, 1], [2, 0, 0, 2], [0, 0, 2, 3], [0, 0, 0, 1]], dtype=float)
    point, direction = core.world_to_local(matrix, [1, 4, 3], [0, 2, 0])
    assert np.allclose(point, [1, 0, 0]) and np.allclose(direction, [1, 0, 0])
    _raises(core.AddonError, core.world_to_local, np.zeros((4, 4)), [0, 0, 0], [0, 0, 1])


def test_a_drag_then_confirm_equals_a_cold_solve():
    vertices, faces, pins = _drag_grid()
    for mode in ("AMAP", "MC", "IAP"):
        session = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode=mode)
        assert session.dimension == "2d" and session.exact == (mode != "AMAP")
        for step in range(1, 11):
            preview = session.update([0.03 * step, 0.02 * step, 0.0])
            assert preview.iterations <= core.DRAG_PREVIEW_ITERATIONS
            moved = session.targets_for(preview.offset)
            assert np.abs(preview.positions[pins] - moved).max() < 1e-12
        result = session.confirm()
        targets = session.targets_for([0.3, 0.2, 0.0])
        cold = core.solve(vertices, faces, pins, targets, mode=mode)
        if session.cold_confirm:
            # An exact stage after AMAP starts cold: Deform's result bit for bit.
            assert np.array_equal(result.vertices, cold.vertices), mode
        else:
            # AMAP goes on from the drag to its one minimiser.
            assert np.abs(result.vertices - cold.vertices).max() < 1e-8 * _extent(vertices)
        assert session.cold_confirm == (mode != "AMAP")
        assert session.total_iterations >= 10
        if mode == "MC":
            assert moebius.measure(vertices, result.vertices, faces)["mc_max"] < 1e-7


def test_a_corner_variable_confirm_goes_on_from_the_drag():
    # CV solves MC in one stage, which the drag has been converging: no cold start.
    vertices, faces = moebius.generate.circular_quad_band(3, 8)
    pins = np.array([0, len(vertices) // 2, len(vertices) - 1])
    session = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC")
    assert session.dimension == "3d" and not session.cold_confirm
    for sphere_mode, cold in (("MC", True), ("AMAP", False)):
        sphere, sphere_faces = moebius.generate.uv_sphere(6, 8)
        ends = np.array([0, len(sphere) - 1])
        other = core.DragSession(sphere, sphere, sphere_faces, ends, ends[-1:], mode=sphere_mode)
        assert other.cold_confirm == cold, sphere_mode


def test_a_drag_with_full_previews_starts_from_the_solution_for_its_targets():
    # The second drag on a target key starts with its pins moved: the first shape shown is the
    # converged solve for them (a chord-step CV solve would stop short of it).
    vertices, faces = moebius.generate.circular_quad_band(8, 16)
    pins = np.array([0, 3, len(vertices) // 2 + 3, len(vertices) - 1])
    targets = vertices[pins].copy()
    targets[-1] += [0.3, 0.2, 0.4]
    start = core.solve(vertices, faces, pins, targets).vertices
    session = core.DragSession(vertices, start, faces, pins, pins[-1:])
    assert not session.relaxed_previews and not session.last.relaxed
    assert session.last.converged
    assert np.abs(session.last.positions - start).max() < 1e-8 * _extent(vertices)


def test_a_relaxed_drag_previews_without_the_polygon_constraints_and_confirms_cold():
    vertices, faces = moebius.generate.circular_quad_band(8, 16)
    pins = np.array([0, 3, len(vertices) // 2 + 3, len(vertices) - 1])
    session = core.DragSession(vertices, vertices, faces, pins, pins[-1:], preview="relaxed")
    assert session.relaxed_previews and session.last.relaxed and session.dimension == "3d"
    for step in range(1, 6):
        preview = session.update([0.04 * step, 0.02 * step, 0.03 * step])
        assert preview.relaxed and preview.error == 0.0
        moved = session.targets_for(preview.offset)
        assert np.abs(preview.positions[pins] - moved).max() < 1e-12
    header = session.header()
    assert header.startswith("Drag Pins: AMAP (relaxed preview), 3d, 1 pin |")
    assert "error " not in header
    # Until the confirm: its polygons are not one Möbius map each yet.
    measured = moebius.measure(vertices, session.last.positions, faces)
    assert measured["polygon_cross_ratio_max"] > 1e-3
    result = session.confirm()
    assert not session.last.relaxed
    cold = core.solve(vertices, faces, pins, session.targets_for([0.2, 0.1, 0.15]))
    # The confirm starts the CV solve where a cold one starts: Deform's result bit for bit.
    assert np.array_equal(result.vertices, cold.vertices)
    assert moebius.measure(vertices, result.vertices, faces)["polygon_cross_ratio_max"] < 1e-7
    # The default keeps this small mesh's previews on its constraints.
    full = core.DragSession(vertices, vertices, faces, pins, pins[-1:])
    assert not full.update([0.04, 0.02, 0.03]).relaxed
    _raises(
        moebius.InvalidArgumentError,
        core.DragSession,
        vertices,
        vertices,
        faces,
        pins,
        pins[-1:],
        preview="fast",
        fragment="preview must be auto, full or relaxed",
    )


def test_a_confirm_in_slices_ends_where_one_confirm_ends():
    vertices, faces, pins = _drag_grid()
    results = []
    for slice_iterations in (None, 1, 3):
        session = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC")
        previews = session.update([0.3, 0.2, 0.0]).total_iterations
        if slice_iterations is None:
            results.append(session.confirm())
            assert session.total_iterations == previews + session.confirm_iterations
            continue
        slices = 1
        while (result := session.confirm_slice(None, slice_iterations)) is None:
            assert session.last.iterations == slice_iterations
            assert session.header().startswith("Drag Pins: confirming MC, 2d | iteration ")
            slices += 1
        assert slices == -(-session.confirm_iterations // slice_iterations) > 1
        assert session.last.total_iterations == previews + session.confirm_iterations
        results.append(result)
    for result in results[1:]:
        assert np.array_equal(result.vertices, results[0].vertices)
        assert result.converged


def test_a_confirm_in_slices_keeps_the_iteration_limit_over_all_slices():
    vertices, faces, pins = _drag_grid()
    session = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC", max_iters=5)
    session.update([0.3, 0.2, 0.0])
    assert session.confirm_slice(None, 2) is None and session.confirm_slice(None, 2) is None
    _raises(
        moebius.ConvergenceError,
        session.confirm_slice,
        None,
        2,
        fragment="did not converge in 5 iterations",
    )
    assert session.confirm_iterations == 5
    # The slice that reaches the limit fails as one confirm with that limit does, naming the
    # worst edge.
    whole = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC", max_iters=5)
    whole.update([0.3, 0.2, 0.0])
    one_call = _raised(moebius.ConvergenceError, whole.confirm)
    sliced = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC", max_iters=5)
    sliced.update([0.3, 0.2, 0.0])
    assert sliced.confirm_slice(None, 2) is None and sliced.confirm_slice(None, 2) is None
    in_slices = _raised(moebius.ConvergenceError, sliced.confirm_slice, None, 2)
    assert "worst at the edge of vertices" in str(one_call)
    assert str(in_slices) == str(one_call)
    # A move of the pins abandons the confirm; the next slice confirms the new targets.
    session.update([0.2, 0.1, 0.0])
    assert session.confirm_iterations is None
    assert session.confirm_slice(None, 1) is None and session.confirm_iterations == 1


def test_a_drag_starts_from_the_target_shape_and_holds_the_other_pins():
    vertices, faces, pins = _drag_grid()
    start = vertices.copy()
    start[pins[0]] += [-0.1, 0.05, 0.0]  # a pin moved in the target before the drag
    session = core.DragSession(vertices, start, faces, pins, pins[2:])
    assert np.allclose(session.last.positions[pins], start[pins], atol=1e-12)
    assert session.last.converged
    step = session.update([0.0, 0.1, 0.0])
    assert np.allclose(step.positions[pins[:2]], start[pins[:2]], atol=1e-12)
    assert np.allclose(step.positions[pins[2:]], start[pins[2:]] + [0.0, 0.1, 0.0], atol=1e-12)
    assert np.array_equal(session.start, start)


def test_a_planar_drag_follows_the_view_ray_in_the_mesh_plane():
    vertices, faces, pins = _drag_grid()
    session = core.DragSession(vertices, vertices, faces, pins, pins[-1:])
    assert np.allclose(np.abs(session.normal), [0, 0, 1])
    # An oblique view: rays along d, through points in a view plane above the mesh.
    direction = np.array([0.3, -0.2, -1.0])
    start = session.anchor + [0.0, 0.0, 0.5]
    point = start + [0.2, 0.1, 0.3]
    offset = session.view_offset(start, direction, point, direction)
    assert abs(offset[2]) == 0.0
    landing = session.anchor + offset
    along = point + direction * ((session.anchor[2] - point[2]) / direction[2])
    grabbed = start + direction * ((session.anchor[2] - start[2]) / direction[2])
    assert np.allclose(landing, session.anchor + along - grabbed)
    # Looking along the plane: the view-plane move, projected into the plane.
    flat = session.view_offset(start, [1.0, 0.0, 0.0], point, [1.0, 0.0, 0.0])
    assert np.allclose(flat, [0.2, 0.1, 0.0])
    step = session.update(offset)
    assert np.allclose(step.positions[pins[-1]], landing, atol=1e-12)


def test_a_surface_drag_moves_in_the_view_plane():
    vertices, faces = moebius.generate.uv_sphere(8, 12)
    count = len(vertices)
    pins = np.array([0, count // 2, count - 1])
    session = core.DragSession(vertices, vertices, faces, pins, pins[-1:], dimension="SURFACE")
    assert session.dimension == "3d" and session.normal is None
    offset = session.view_offset([0, 0, 0], [0, 0, -1], [0.1, -0.2, 0.05], [0, 0.1, -1])
    assert np.allclose(offset, [0.1, -0.2, 0.05])
    for step in range(1, 6):
        preview = session.update(offset * step / 5)
    assert np.allclose(preview.positions[pins[-1]], vertices[pins[-1]] + offset, atol=1e-12)
    result = session.confirm()
    cold = core.solve(vertices, faces, pins, session.targets_for(offset))
    assert np.abs(result.vertices - cold.vertices).max() < 1e-8 * _extent(vertices)


def test_refine_continues_until_settled():
    vertices, faces, pins = _drag_grid()
    session = core.DragSession(vertices, vertices, faces, pins, pins[-1:], preview_iters=1)
    step = session.update([0.4, 0.3, 0.0])
    assert step.iterations == 1 and not step.converged
    rounds = 0
    while step is not None and rounds < 100:
        step = session.refine()
        rounds += 1
    assert session.last.converged and session.refine() is None
    assert rounds > 1


def _settled(session):
    """Refines the preview until it settled; the session."""
    rounds = 0
    while session.refine() is not None and rounds < 100:
        rounds += 1
    assert session.last.converged
    return session


def test_solving_ahead_while_the_mouse_rests_leaves_the_confirm_nothing_to_do():
    vertices, faces, pins = _drag_grid()
    offset = [0.3, 0.2, 0.0]
    # The same drag confirmed without solving ahead, after the same rest.
    plain = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC")
    plain.update(offset)
    expected = _settled(plain).confirm()
    for slice_iterations in (1, 4, None):
        session = core.DragSession(
            vertices, vertices, faces, pins, pins[-1:], mode="MC", ahead_delay=0.0
        )
        session.update(offset)
        preview = _settled(session).last
        slices = 0
        while session.solved is None and slices < 200:
            assert session.solve_ahead(None, slice_iterations)
            slices += 1
            # The preview stays on show while the exact stage runs ahead.
            assert session.last is preview
            assert f"MC ahead: iteration {session.confirm_iterations}" in session.header() or (
                session.solved is not None
            )
        assert slices == -(-session.confirm_iterations // (slice_iterations or 10**9))
        assert "MC solved ahead" in session.header() and not session.solve_ahead(None, 1)
        assert session.confirm_iterations == plain.confirm_iterations
        # The drag's count has every iteration it ran: the previews' and those solved ahead.
        previews = preview.total_iterations
        assert session.total_iterations == previews + session.confirm_iterations
        result = session.confirm_slice(None, 1)
        assert result is session.solved and session.confirming
        assert session.last.total_iterations == previews + session.confirm_iterations
        assert np.array_equal(result.vertices, expected.vertices)
        assert np.array_equal(session.last.positions, expected.vertices)


def test_solving_ahead_waits_for_a_settled_preview_and_a_resting_mouse():
    vertices, faces, pins = _drag_grid()
    for mode, delay in (("MC", 3600.0), ("MC", None), ("AMAP", 0.0)):
        session = core.DragSession(
            vertices, vertices, faces, pins, pins[-1:], mode=mode, ahead_delay=delay
        )
        session.update([0.3, 0.2, 0.0])
        assert not _settled(session).solve_ahead(None, 1)
        assert session.confirm_iterations is None
    session = core.DragSession(
        vertices, vertices, faces, pins, pins[-1:], mode="IAP", preview_iters=1, ahead_delay=0.0
    )
    session.update([0.3, 0.2, 0.0])
    assert not session.last.converged and not session.solve_ahead(None, 1)
    assert _settled(session).solve_ahead(None, 1) and session.confirm_iterations == 1


def test_a_move_abandons_what_was_solved_ahead():
    vertices, faces, pins = _drag_grid()
    session = core.DragSession(
        vertices, vertices, faces, pins, pins[-1:], mode="MC", ahead_delay=0.0
    )
    session.update([0.3, 0.2, 0.0])
    assert _settled(session).solve_ahead(None, 2) and session.confirm_iterations == 2
    moved = session.update([0.2, 0.1, 0.0])
    assert session.confirm_iterations is None and session.solved is None
    # The drag goes on as if nothing had been solved ahead (its deformer was not touched).
    plain = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC")
    plain.update([0.3, 0.2, 0.0])
    assert np.array_equal(_settled(plain).update([0.2, 0.1, 0.0]).positions, moved.positions)
    assert "ahead" not in session.header()
    result = _settled(session).confirm()
    cold = moebius.deform(
        vertices, faces, pins, session.targets_for([0.2, 0.1, 0.0]), mode="mc", check=True
    )
    assert result.converged and np.array_equal(result.vertices, cold.vertices)


def test_a_failure_ahead_keeps_the_drag_and_the_confirm_reports_it():
    vertices, faces, pins = _drag_grid()
    whole = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC", max_iters=5)
    whole.update([0.3, 0.2, 0.0])
    expected = str(_raised(moebius.ConvergenceError, _settled(whole).confirm))
    session = core.DragSession(
        vertices, vertices, faces, pins, pins[-1:], mode="MC", max_iters=5, ahead_delay=0.0
    )
    session.update([0.3, 0.2, 0.0])
    _settled(session)
    slices = 0
    while session.solve_ahead(None, 2) and slices < 10:
        slices += 1
    assert slices == 3 and session.solved is None
    assert "MC failed ahead" in session.header()
    assert str(_raised(moebius.ConvergenceError, session.confirm)) == expected
    # A move before the confirm starts afresh.
    session.update([0.3, 0.25, 0.0])
    assert "ahead" not in session.header() and _settled(session).solve_ahead(None, 2)


def test_the_drag_header_shows_mode_iteration_and_error():
    vertices, faces, pins = _drag_grid()
    session = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC")
    step = session.update([0.1, 0.0, 0.0])
    header = session.header()
    assert header.startswith("Drag Pins: MC (AMAP preview), 2d, 1 pin |")
    assert f"iteration {step.total_iterations}" in header and "error " in header
    assert (
        "AMAP preview" not in core.DragSession(vertices, vertices, faces, pins, pins[-1:]).header()
    )
    assert "Left Click" in core.DRAG_STATUS and "Esc" in core.DRAG_STATUS


def test_drag_errors_are_typed_and_leave_the_session_usable():
    vertices, faces, pins = _drag_grid()
    _raises(
        core.AddonError,
        core.DragSession,
        vertices,
        vertices,
        faces,
        pins,
        [5],
        fragment="vertex 5 is dragged but not pinned",
    )
    _raises(core.AddonError, core.DragSession, vertices, vertices, faces, pins, [], fragment="no")
    session = core.DragSession(vertices, vertices, faces, pins, pins[-1:])
    _raises(moebius.InvalidPinsError, session.update, [np.nan, 0.0, 0.0], fragment="not finite")
    _raises(moebius.InvalidPinsError, session.update, [0.0, 0.0, 0.3], fragment="off the mesh")
    assert np.array_equal(session.offset, [0.0, 0.0, 0.0])
    session.update([0.1, 0.0, 0.0])
    assert session.confirm().converged
    stuck = core.DragSession(vertices, vertices, faces, pins, pins[-1:], mode="MC", max_iters=2)
    stuck.update([0.5, 0.4, 0.0])
    _raises(moebius.ConvergenceError, stuck.confirm, fragment="did not converge")
