"""The demo's set-up is the periodic grid's base condition (docs/experiments.md), in real
Blender: the same solver settings, and the first frame converged before the bake, as the
grid converges phase 0 before its first cycle."""

from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

from coupled_spine_addon.headless import demo  # noqa: E402
from coupled_spine_addon.solving import bake  # noqa: E402
from experiments import grid  # noqa: E402
from solver.body import scenarios  # noqa: E402


def _hand_errors(obj) -> list[float]:
    errors = []
    for task in obj.coupled_spine.tasks:
        if task.target.coupled_spine_path.enabled:
            tip = obj.matrix_world @ obj.pose.bones[task.bone].tail
            errors.append((tip - task.target.matrix_world.translation).length)
    return errors


def test_demo_settings_are_the_grid_base_condition(addon):
    base = grid.Condition()  # spine 8, 3 iterations, eight 0.5 m, 30 frames, no posture
    built = demo.build_scene(cycles=1, period=demo.PERIOD)
    assert (base.frames, base.iterations) == (demo.PERIOD, demo.ITERATIONS)
    assert (grid.TOLERANCE, grid.WARMUP) == (demo.TOLERANCE, demo.WARMUP)
    for obj in built["armatures"]:
        s = obj.coupled_spine
        assert s.inequality_method == "EXACT" and not s.use_posture
        assert s.iterations == base.iterations and s.min_progress == 0.0
        assert s.damping == pytest.approx(scenarios.PERIODIC_DAMPING)
        assert s.tolerance == pytest.approx(grid.TOLERANCE)
        paths = [t.target.coupled_spine_path for t in s.tasks]
        paths = [p for p in paths if p.enabled]
        assert len(paths) == 2
        assert all(p.size == pytest.approx(base.size) for p in paths)


def test_warm_up_converges_the_first_frame_and_the_bake_starts_there(addon):
    built = demo.build_scene(cycles=1, period=12)
    scene, armatures = built["scene"], built["armatures"]
    scene.frame_set(1)
    at_rest = {obj.name: _hand_errors(obj) for obj in armatures}
    demo.warm_up(scene, armatures)
    bpy.context.view_layer.update()
    warmed = {obj.name: _hand_errors(obj) for obj in armatures}
    for obj in armatures:
        assert min(at_rest[obj.name]) > 0.3  # the T-pose hands are far from the bar
        assert max(warmed[obj.name]) < 2e-3
    poses = {o.name: [pb.rotation_quaternion.copy() for pb in o.pose.bones] for o in armatures}
    baker = bake.Baker(scene, list(armatures), 1, 2, period=12, cycle_tolerance=0.0,
                       from_rest=False)
    baker.step()  # frame 1, warm-started from the warmed pose: it hardly moves
    baker.show()
    bpy.context.view_layer.update()
    for obj in armatures:
        assert max(_hand_errors(obj)) < 2e-3
        moved = max(
            a.rotation_difference(b).angle
            for a, b in zip(poses[obj.name], (pb.rotation_quaternion for pb in obj.pose.bones),
                            strict=True)
        )
        assert moved < 0.05
    baker.cancel()
