"""Building rigs: bone names, frames, locks, IK limits, collections, coupling; and reading them
back into a skeleton that is the model's own."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from coupled_spine_addon.bridge import description, rig  # noqa: E402
from coupled_spine_addon.bridge.channels import AXES, channel_map  # noqa: E402
from coupled_spine_addon.solver.body import hanim  # noqa: E402
from coupled_spine_addon.solver.body.models import SPINES, build_model  # noqa: E402
from coupled_spine_addon.solver.skeleton import JointType  # noqa: E402

MODELS = [(s, b) for s in SPINES for b in ("full", "spine")]


def _dof_map(model_sk, rebuilt_sk):
    assert set(model_sk.dof_names) == set(rebuilt_sk.dof_names)
    return np.array([rebuilt_sk.dof_index[n] for n in model_sk.dof_names])


@pytest.mark.parametrize(("spine", "body"), MODELS)
def test_every_model_becomes_its_hanim_bones_and_reads_back_as_the_model(humanoid, spine, body):
    obj = humanoid(spine.upper(), body.upper())
    model = build_model(spine, body)
    sk = model.skeleton
    names = [b.name for b in obj.data.bones]
    assert sorted(names) == sorted({j.bone_name for j in sk.joints})
    assert set(names) <= hanim.JOINT_NAMES  # H-Anim 2.0 names only
    for bone in obj.data.bones:  # parent = bone of the parent joint
        first = next(j for j in sk.joints if j.bone_name == bone.name)
        parent = sk.joint(first.parent).bone_name if first.parent else None
        assert (bone.parent.name if bone.parent else None) == parent
        assert bone.length == pytest.approx(model.bone_lengths[bone.name], abs=1e-6)

    rebuilt = description.read_rig(obj)
    assert rebuilt.problems == ()
    idx = _dof_map(sk, rebuilt.skeleton)
    # limits equal (float32 storage), unlimited stays unlimited
    np.testing.assert_allclose(rebuilt.skeleton.lower[idx], sk.lower, atol=1e-6)
    np.testing.assert_allclose(rebuilt.skeleton.upper[idx], sk.upper, atol=1e-6)
    # same kinematics and mass distribution at a random configuration
    q = np.random.default_rng(3).normal(scale=0.3, size=sk.n_dofs)
    q_rebuilt = np.zeros(rebuilt.skeleton.n_dofs)
    q_rebuilt[idx] = q
    a, b = sk.forward(q), rebuilt.skeleton.forward(q_rebuilt)
    for j in sk.joints:
        k = rebuilt.skeleton.index[j.name]
        np.testing.assert_allclose(b.positions[k] * rebuilt.to_world,  # in metres again
                                   a.positions[sk.index[j.name]], atol=1e-6)
        np.testing.assert_allclose(b.rotations[k], a.rotations[sk.index[j.name]], atol=1e-6)
    np.testing.assert_allclose(b.com() * rebuilt.to_world, a.com(), atol=1e-6)
    assert rebuilt.skeleton.total_mass == pytest.approx(sk.total_mass, rel=1e-6)
    # the coupling, term by term
    for mine, theirs in ((rebuilt.equalities, model.equalities),
                         (rebuilt.inequalities, model.inequalities)):
        assert [c.name for c in mine] == [c.name for c in theirs]
        for c, d in zip(mine, theirs, strict=True):
            assert c.coeffs.keys() == d.coeffs.keys()
            for dof, value in d.coeffs.items():
                assert c.coeffs[dof] == pytest.approx(value, abs=1e-6)
    assert [c.value for c in rebuilt.equalities] == pytest.approx(
        [c.value for c in model.equalities], abs=1e-6)
    assert [c.bound for c in rebuilt.inequalities] == pytest.approx(
        [c.bound for c in model.inequalities], abs=1e-6)


def _expected_free(joint_types):
    """Free local axes of a bone from its joints' types (the paper's joint models)."""
    if joint_types == [JointType.SWING, JointType.REVOLUTE]:
        return (True, True, True)
    (t,) = joint_types
    return {
        JointType.FIXED: (False, False, False),
        JointType.SWING: (True, False, True),
        JointType.BALL: (True, True, True),
        JointType.FREE: (True, True, True),
    }.get(t)


@pytest.mark.parametrize("spine", SPINES)
def test_locks_follow_the_joint_kind(humanoid, spine):
    obj = humanoid(spine.upper(), "FULL")
    sk = build_model(spine, "full").skeleton
    seen = set()
    for pb in obj.pose.bones:
        joints = [j for j in sk.joints if j.bone_name == pb.name]
        types = [j.type for j in joints]
        free = _expected_free(types)
        if free is None:  # a revolute joint: free about its own axis only
            axis = int(np.argmax(np.abs(joints[0].axis)))
            free = tuple(k == axis for k in range(3))
        seen.add(tuple(t.name for t in types))
        assert tuple(not pb.lock_rotation[k] for k in range(3)) == free, pb.name
        assert (not pb.lock_ik_x, not pb.lock_ik_y, not pb.lock_ik_z) == free, pb.name
        assert pb.rotation_mode == "QUATERNION"
        assert all(pb.lock_location) == (types != [JointType.FREE])
    if spine.startswith("coupled"):  # the paper's joints: swing, twist-only, swing+twist
        assert {("SWING",), ("SWING", "REVOLUTE")} <= seen
    else:
        assert ("BALL",) in seen


def test_limits_live_in_the_ik_panel_within_blender_ranges(humanoid):
    obj = humanoid("COUPLED24", "FULL")
    sk = build_model("coupled24", "full").skeleton
    chans = channel_map(sk)
    checked = 0
    for (bone, axis), c in chans.items():
        pb = obj.pose.bones[bone]
        a = AXES[axis].lower()
        lo, hi = sk.lower[c.index], sk.upper[c.index]
        if not (np.isfinite(lo) or np.isfinite(hi)):
            assert not getattr(pb, f"use_ik_limit_{a}")
            continue
        assert getattr(pb, f"use_ik_limit_{a}")
        ik_min, ik_max = getattr(pb, f"ik_min_{a}"), getattr(pb, f"ik_max_{a}")
        assert -math.pi <= ik_min <= 0.0 <= ik_max <= math.pi
        expected = (lo, hi) if c.sign > 0 else (-hi, -lo)  # e.g. the elbow turns about -Z
        assert (ik_min, ik_max) == pytest.approx(expected, abs=1e-6)
        checked += 1
    assert checked > 40


def test_editing_an_ik_limit_changes_the_solved_skeleton(humanoid):
    obj = humanoid("COUPLED24", "FULL")
    before = description.read_rig(obj).skeleton
    pb = obj.pose.bones["vl5"]
    pb.ik_min_x, pb.ik_max_x = -0.05, 0.07
    pb.use_ik_limit_z = False
    pb.lock_ik_y = False  # a swing bone: no twist dof there, nothing changes
    elbow = obj.pose.bones["l_elbow"]
    elbow.ik_max_z = 0.0
    elbow.ik_min_z = -1.0  # the elbow's dof turns about -Z: its bounds become [0, 1]
    after = description.read_rig(obj).skeleton
    k = after.dof_index
    assert (after.lower[k["vl5.sx"]], after.upper[k["vl5.sx"]]) == pytest.approx((-0.05, 0.07))
    assert np.isinf(after.lower[k["vl5.sz"]]) and np.isinf(after.upper[k["vl5.sz"]])
    assert np.isfinite(before.lower[before.dof_index["vl5.sz"]])
    assert (after.lower[k["l_elbow"]], after.upper[k["l_elbow"]]) == pytest.approx((0.0, 1.0))
    assert after.dof_names == before.dof_names
    # locking a free axis freezes that dof
    obj.pose.bones["skullbase"].lock_ik_y = True
    locked = description.read_rig(obj).skeleton
    assert locked.lower[k["skullbase.ry"]] == locked.upper[k["skullbase.ry"]] == 0.0


def test_bone_collections_props_and_placement(humanoid):
    bpy.context.scene.cursor.location = (1.0, -2.0, 0.5)
    obj = humanoid("COUPLED8", "FULL", height=1.6)
    model = build_model("coupled8", "full", height=1.6)
    assert tuple(obj.location) == pytest.approx((1.0, -2.0, 0.5))
    collections = {c.name: {b.name for b in c.bones} for c in obj.data.collections_all}
    for region, bones in model.regions.items():
        assert collections[region] == set(bones)
    for j in model.skeleton.joints:
        props = obj.data.bones[j.bone_name].coupled_spine
        if j.mass:
            assert props.mass == pytest.approx(j.mass, rel=1e-6)
            assert tuple(props.com) == pytest.approx(tuple(j.com), abs=1e-6)
    assert obj.data.bones["vl5"].coupled_spine.kind == "SWING"
    assert obj.data.bones["l_knee"].coupled_spine.kind == "REVOLUTE"
    assert obj.data.coupled_spine.model.startswith("coupled8/full")
    # rest frames: Blender's bone matrices are the joints' rest frames
    rest = model.skeleton.forward(model.skeleton.zero())
    for bone in obj.data.bones:
        j = model.skeleton.index[bone.name]
        m = np.array(bone.matrix_local)
        np.testing.assert_allclose(m[:3, :3], rest.rotations[j], atol=1e-6)
        np.testing.assert_allclose(m[:3, 3], rest.positions[j], atol=1e-6)


def test_a_failed_build_leaves_nothing_behind(addon):
    model = build_model("coupled8", "spine")
    before = (len(bpy.data.objects), len(bpy.data.armatures))
    lengths = dict(model.bone_lengths)
    lengths["vl1"] = float("nan")
    with pytest.raises(rig.RigError, match="vl1"):  # refused while describing
        rig.build_rig(bpy.context, _replace(model, bone_lengths=lengths))
    # refused by Blender half-way (in edit mode): a bone name longer than Blender allows
    long = "v" * 80
    bad = _rename_bone(model, "vc2", long)
    with pytest.raises(rig.RigError, match="renamed"):
        rig.build_rig(bpy.context, bad)
    assert (len(bpy.data.objects), len(bpy.data.armatures)) == before
    assert bpy.context.mode == "OBJECT"
    obj, _ = rig.build_rig(bpy.context, model)  # and a good one still builds
    assert len(obj.data.bones) == len({j.bone_name for j in model.skeleton.joints})


def _replace(model, **changes):
    import dataclasses

    return dataclasses.replace(model, **changes)


def _rename_bone(model, old, new):
    import dataclasses

    from coupled_spine_addon.solver.skeleton import Skeleton

    def rename(name):
        return None if name is None else (new + name[len(old):] if name.startswith(old) and
                                           name[len(old):] in ("", ".twist") else name)

    joints = [dataclasses.replace(j, name=rename(j.name), parent=rename(j.parent),
                                  bone=rename(j.bone)) for j in model.skeleton.joints]
    lengths = {rename(k): v for k, v in model.bone_lengths.items()}
    regions = {r: tuple(rename(b) for b in bones) for r, bones in model.regions.items()}
    return dataclasses.replace(model, skeleton=Skeleton(joints), bone_lengths=lengths,
                               regions=regions, equalities=(), inequalities=())


def test_add_humanoid_is_in_the_add_armature_menu(addon):
    from coupled_spine_addon.ui.operators import humanoid

    draw_funcs = bpy.types.VIEW3D_MT_armature_add._dyn_ui_initialize()
    assert humanoid.menu_add_armature in draw_funcs
