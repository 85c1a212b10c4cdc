"""A scaled armature (object scale 0.01, bones in centimetres: a Mixamo or Unreal import)
solves exactly as the same rig at scale 1 in metres: same world pose, same iterations, goals
met to the tolerance in world metres."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

from coupled_spine_addon.bridge import adoption, description, pose, rig  # noqa: E402
from coupled_spine_addon.solver.body.models import build_model  # noqa: E402
from coupled_spine_addon.solving import armature  # noqa: E402

CM = 100.0  #: armature units per metre of the scaled rig


def _scaled(spec: rig.RigSpec, factor: float) -> rig.RigSpec:
    """``spec`` with every length times ``factor`` (rest positions, lengths, centres of mass)."""
    bones = []
    for b in spec.bones:
        matrix = b.matrix.copy()
        matrix[:3, 3] *= factor
        bones.append(dataclasses.replace(b, matrix=matrix, length=b.length * factor,
                                         com=tuple(factor * c for c in b.com)))
    return dataclasses.replace(spec, bones=tuple(bones))


def _pair() -> tuple:
    """The coupled8 H-Anim humanoid twice at the origin: in metres at scale 1, and in
    centimetres at object scale 0.01 (the same world size)."""
    spec = rig.describe(build_model("coupled8", "full"))
    metres = rig.build(bpy.context, spec, "Metres")
    centimetres = rig.build(bpy.context, _scaled(spec, CM), "Centimetres")
    centimetres.scale = (1.0 / CM,) * 3
    bpy.context.view_layer.update()
    return metres, centimetres


def _add_goals(obj, goal) -> list:
    """A hand reaching forward and down, the head turned, the centre of mass shifted; the same
    world offsets whatever the armature's scale."""
    hand = goal(obj, "l_radiocarpal", point="TAIL", priority=2)
    hand.target.location += Vector((0.08, -0.12, -0.15))
    head = goal(obj, "skullbase", kind="ORIENTATION", priority=1)
    head.target.rotation_euler = (0.2, -0.1, 0.3)
    com = goal(obj, kind="COM", priority=0)
    com.com_axes = "GROUND"
    com.target.location += Vector((0.02, 0.01, 0.0))
    return [hand, head, com]


def _solve(obj) -> armature.Outcome:
    bpy.context.view_layer.update()
    outcome = armature.solve(obj, bpy.context.evaluated_depsgraph_get(),
                                     bpy.context.scene)
    assert outcome.solved and outcome.problems == [], outcome.problems
    bpy.context.view_layer.update()
    return outcome


def _world_pose(obj) -> np.ndarray:
    """Every pose bone's world head, tail and rotation (bones x 15)."""
    world = obj.matrix_world
    rows = []
    for pb in obj.pose.bones:
        m = world @ pb.matrix
        rotation = np.array(m.to_3x3().normalized())
        rows.append([*(world @ pb.head), *(world @ pb.tail), *rotation.ravel()])
    return np.array(rows)


def _assert_same_world_pose(a, b) -> None:
    pa, pb = _world_pose(a), _world_pose(b)
    scale = np.max(np.abs(pa))
    assert np.max(np.abs(pa - pb)) <= 1e-6 * scale, np.max(np.abs(pa - pb))


def test_armature_unit_is_the_object_scale(addon):
    metres, centimetres = _pair()
    assert description.armature_unit(metres) == 1.0
    assert description.armature_unit(centimetres) == 0.01  # float32 noise rounded off
    a, b = description.read_rig(metres), description.read_rig(centimetres)
    assert b.unit == 0.01
    assert np.allclose(b.skeleton.forward(b.skeleton.zero()).positions,
                       a.skeleton.forward(a.skeleton.zero()).positions, rtol=0, atol=1e-6)
    assert b.lengths["l_radiocarpal"] == pytest.approx(a.lengths["l_radiocarpal"], rel=1e-6)
    assert b.skeleton.total_mass == pytest.approx(a.skeleton.total_mass)


def test_a_centimetre_rig_solves_as_the_same_rig_in_metres(addon, goal):
    metres, centimetres = _pair()
    tasks = {obj.name: _add_goals(obj, goal) for obj in (metres, centimetres)}
    bpy.context.view_layer.update()
    for a, b in zip(tasks["Metres"], tasks["Centimetres"], strict=True):
        assert np.allclose(a.target.matrix_world, b.target.matrix_world, atol=1e-6)
    for obj in (metres, centimetres):
        obj.coupled_spine.solve_iterations = 200
    outcomes = {obj.name: _solve(obj) for obj in (metres, centimetres)}
    a, b = outcomes["Metres"].result, outcomes["Centimetres"].result
    assert a.converged and b.converged
    assert abs(len(a.iterations) - len(b.iterations)) <= 1
    assert len(b.iterations) < 50  # not the ~100x a solve in centimetres needed
    _assert_same_world_pose(metres, centimetres)
    # The hand's goal is met to the tolerance in world metres.
    tolerance = centimetres.coupled_spine.tolerance
    hand = tasks["Centimetres"][0]
    tail = centimetres.matrix_world @ centimetres.pose.bones["l_radiocarpal"].tail
    assert (tail - hand.target.matrix_world.translation).length <= tolerance * (1 + 1e-6)
    assert b.errors[2] <= tolerance
    # The root's translation (a free bone) went back to centimetres in the pose.
    rig_b = description.read_rig(centimetres)
    assert np.allclose(pose.read_pose(centimetres, rig_b), b.q, atol=1e-6)


def test_a_goal_added_on_a_scaled_rig_sits_on_its_centre_of_mass(addon, goal):
    _metres, centimetres = _pair()
    com = goal(centimetres, kind="COM")
    model = description.read_rig(centimetres)
    world = model.skeleton.forward(model.skeleton.zero()).com()  # metres, the rig's space
    assert np.allclose(np.array(com.target.matrix_world.translation), world, atol=1e-6)


def test_an_adopted_centimetre_rig_solves_as_in_metres(addon, goal):
    metres, centimetres = _pair()
    for obj in (metres, centimetres):
        obj.data.coupled_spine.constraints.clear()
        adoption.adopt(obj, adoption.find_chain(obj.data, "HANIM"))
    a_in, b_in = description.rig_inputs(metres), description.rig_inputs(centimetres)
    for pa, pb in zip(a_in.props, b_in.props, strict=True):
        assert pa[2] == pytest.approx(pb[2], rel=1e-5)  # kg: not scaled
        assert np.allclose(np.multiply(pa[3], CM), pb[3], rtol=1e-4, atol=1e-4)
    hands = [goal(obj, "l_radiocarpal", point="TAIL") for obj in (metres, centimetres)]
    for hand in hands:
        hand.target.location += Vector((0.05, -0.1, -0.1))
    a, b = _solve(metres).result, _solve(centimetres).result
    assert a.converged and b.converged
    assert abs(len(a.iterations) - len(b.iterations)) <= 1
    _assert_same_world_pose(metres, centimetres)
