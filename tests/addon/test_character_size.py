"""Every character solves at one size: a 5 cm figure, a 100 m giant and a rig in centimetres at
object scale 0.01 follow the same relative goal motion with the same relative error and the
same iterations per frame as the 1.75 m humanoid."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

from coupled_spine_addon.bridge import description, rig  # noqa: E402
from coupled_spine_addon.solver.body.models import build_model  # noqa: E402
from coupled_spine_addon.solving import handlers  # noqa: E402

BONE = "l_radiocarpal"
STATURE = 1.75  #: metres, the humanoid the add-on builds
#: Per frame, in statures: a hand goal moving 1.3 % of the character's height a frame.
MOVES = [(0.013, -0.004, 0.002), (0.004, -0.012, 0.003), (-0.002, -0.006, 0.011),
         (-0.012, 0.003, 0.004), (0.003, 0.012, -0.004), (0.008, 0.006, -0.008)]


def _built(bone_factor: float, object_scale: float):
    """The coupled8 humanoid with its bones times ``bone_factor`` (armature units) at object
    scale ``object_scale``: ``bone_factor * object_scale * 1.75`` metres tall."""
    spec = rig.describe(build_model("coupled8", "full"))
    bones = []
    for b in spec.bones:
        matrix = b.matrix.copy()
        matrix[:3, 3] *= bone_factor
        bones.append(dataclasses.replace(b, matrix=matrix, length=b.length * bone_factor,
                                         com=tuple(bone_factor * c for c in b.com)))
    obj = rig.build(bpy.context, dataclasses.replace(spec, bones=tuple(bones)), "Sized")
    obj.scale = (object_scale,) * 3
    bpy.context.view_layer.update()
    return obj


def _follow(obj, goal, stature: float) -> tuple[list[float], list[int]]:
    """Live frames following :data:`MOVES` (scaled to ``stature``): per frame, the hand's
    distance to its goal in statures and the iterations."""
    task = goal(obj, BONE, point="TAIL")
    s = obj.coupled_spine
    s.enabled = True
    bpy.context.scene.frame_set(1)
    errors, iterations = [], []
    for k, move in enumerate(MOVES):
        task.target.location += Vector(move) * stature
        bpy.context.scene.frame_set(2 + k)
        outcome = handlers.last_outcome(obj.name)
        assert outcome is not None and outcome.solved, outcome and outcome.problems
        depsgraph = bpy.context.evaluated_depsgraph_get()
        arm = obj.evaluated_get(depsgraph)
        tail = arm.matrix_world @ arm.pose.bones[BONE].tail
        goal_at = task.target.evaluated_get(depsgraph).matrix_world.translation
        errors.append((tail - goal_at).length / stature)
        iterations.append(len(outcome.result.iterations))
    s.enabled = False
    return errors, iterations


SIZES = {  # name: (bone factor, object scale)
    "1.75 m": (1.0, 1.0),
    "5 cm": (1.0, 0.05 / STATURE),
    "100 m": (1.0, 100.0 / STATURE),
    "centimetres at scale 0.01": (100.0, 0.01),
    "100 m in its bones": (100.0 / STATURE, 1.0),
}


def test_every_size_follows_a_relative_motion_alike(addon, goal):
    runs = {}
    for name, (bones, scale) in SIZES.items():
        obj = _built(bones, scale)
        runs[name] = _follow(obj, goal, STATURE * bones * scale)
        bpy.data.objects.remove(obj)
    errors, iterations = runs["1.75 m"]
    assert max(errors) < 1e-3 / STATURE * 1.01  # within Live Tolerance at 1.75 m
    for name, (other_errors, other_iterations) in runs.items():
        assert other_iterations == iterations, (name, other_iterations, iterations)
        assert np.allclose(other_errors, errors, rtol=1e-3, atol=1e-7), (name, other_errors,
                                                                         errors)


def test_the_solver_sees_every_size_at_the_reference_size(addon):
    reference = description.read_rig(_built(1.0, 1.0))
    for bones, scale in SIZES.values():
        obj = _built(bones, scale)
        model = description.read_rig(obj)
        assert model.lengths[BONE] == pytest.approx(reference.lengths[BONE], rel=1e-6)
        assert model.to_world == pytest.approx(bones * scale, rel=1e-5)
    assert reference.to_solver == 1.0  # the add-on's humanoid is the reference itself

