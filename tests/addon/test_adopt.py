"""Adopting armatures no one here designed: Rigify's human metarig and the rig Rigify generates
from it, and armatures built with the names, hierarchy, units and bone rolls of a Mixamo
character, Unreal's mannequin and a VRM avatar.  Goals are checked with Blender's own
evaluation of the pose; adopt then clear must leave the armature exactly as it was.

The roll, unit and facing conventions of the built armatures are this project's reading of
how those rigs arrive in Blender (FBX: centimetres under a 0.01 object scale; VRM 0.x through
glTF: facing +Y); they are chosen so that the three differ from each other and from Rigify.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402
from rigify_addon import enable_rigify  # noqa: E402

from coupled_spine_addon.bridge import adoption, description, keyframes  # noqa: E402
from coupled_spine_addon.bridge.channels import AXES  # noqa: E402
from coupled_spine_addon.bridge.pose import read_pose  # noqa: E402
from coupled_spine_addon.solving import armature  # noqa: E402


def _metarig():
    enable_rigify()
    bpy.ops.object.armature_human_metarig_add()
    return bpy.context.active_object


def _generated():
    meta = _metarig()
    bpy.ops.pose.rigify_generate()
    rig = bpy.context.active_object
    assert rig is not meta and rig.type == "ARMATURE"
    return rig


def _build(name, bones, roll_deg=0.0, scale=1.0):
    """An armature of ``bones`` = [(name, parent, head, tail)], every bone rolled alike."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    obj.scale = (scale,) * 3
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for bname, parent, head, tail in bones:
        eb = arm.edit_bones.new(bname)
        eb.head, eb.tail = head, tail
        eb.roll = math.radians(roll_deg)
        if parent:
            eb.parent = arm.edit_bones[parent]
            eb.use_connect = (eb.parent.tail - eb.head).length < 1e-6
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def _humanoid(names, facing=-1.0, unit=1.0):
    """Joint positions of a 1.8 m character (``unit`` per metre) facing ``facing`` * Y, and
    the bones ``names`` gives per body part: spine (pelvis first, head last, head top), legs
    and arms of the left side (mirrored to the right by the names' side keys)."""
    f = facing
    z = [0.98, 1.08, 1.20, 1.33, 1.50, 1.60, 1.78]  # pelvis .. head, head top
    spine = names["spine"]
    pts = [(0.0, 0.01 * f * i * (i % 2), h) for i, h in enumerate(z)]
    out = []
    for i, n in enumerate(spine):
        parent = names.get("root") if i == 0 else spine[i - 1]
        head, tail = pts[i], pts[min(i + 1, len(pts) - 1)]
        if i == len(spine) - 1:
            tail = pts[-1]
        out.append((n, parent, head, tail))
    for side, sx in (("L", 1.0), ("R", -1.0)):
        leg = [(0.09 * sx, 0, 0.93), (0.09 * sx, 0.01 * f, 0.50), (0.09 * sx, -0.02 * f, 0.08),
               (0.09 * sx, 0.12 * f, 0.01), (0.09 * sx, 0.18 * f, 0.01)]
        arm = [(0.04 * sx, 0, 1.45), (0.17 * sx, 0, 1.45), (0.45 * sx, 0, 1.45),
               (0.70 * sx, 0, 1.45), (0.80 * sx, 0, 1.45)]
        for chain, parent, points in ((names["leg"], spine[0], leg),
                                      (names["arm"], spine[names["arm_from"]], arm)):
            prev = parent
            for k, n in enumerate(chain):
                bname = n.format(side=side, s=side.lower(), Side="Left" if sx > 0 else "Right",
                                 side_l="left" if sx > 0 else "right")
                out.append((bname, prev, points[k], points[k + 1]))
                prev = bname
    if names.get("root"):
        out.insert(0, (names["root"], None, (0, 0, 0), (0, -0.2 * f, 0)))
    return [(n, p, tuple(c * unit for c in h), tuple(c * unit for c in t)) for n, p, h, t in out]


def _mixamo():
    p = "mixamorig:"
    names = {
        "spine": [p + n for n in ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head")],
        "leg": [p + "{Side}" + n for n in ("UpLeg", "Leg", "Foot", "ToeBase")],
        "arm": [p + "{Side}" + n for n in ("Shoulder", "Arm", "ForeArm", "Hand")],
        "arm_from": 3,
    }
    return _build("Mixamo", _humanoid(names, unit=100.0), roll_deg=0.0, scale=0.01)


def _unreal():
    names = {
        "root": "root",
        "spine": ["pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head"],
        "leg": ["thigh_{s}", "calf_{s}", "foot_{s}", "ball_{s}"],
        "arm": ["clavicle_{s}", "upperarm_{s}", "lowerarm_{s}", "hand_{s}"],
        "arm_from": 3,
    }
    return _build("Mannequin", _humanoid(names, unit=100.0), roll_deg=90.0, scale=0.01)


def _vrm():
    names = {
        "spine": ["hips", "spine", "chest", "upperChest", "neck", "head"],
        "leg": ["{side_l}UpperLeg", "{side_l}LowerLeg", "{side_l}Foot", "{side_l}Toes"],
        "arm": ["{side_l}Shoulder", "{side_l}UpperArm", "{side_l}LowerArm", "{side_l}Hand"],
        "arm_from": 3,
    }
    return _build("Avatar", _humanoid(names, facing=1.0), roll_deg=30.0)


RIGS = {
    "RIGIFY_META": (_metarig, "spine.001"),
    "RIGIFY": (_generated, "spine_fk.002"),
    "MIXAMO": (_mixamo, "mixamorig:Spine"),
    "UNREAL": (_unreal, "spine_01"),
    "VRM": (_vrm, "spine"),
}


def _evaluated(obj):
    bpy.context.view_layer.update()
    return {pb.name: np.array(obj.matrix_world @ pb.matrix) for pb in obj.pose.bones}


def _world_tail(obj, bone):
    bpy.context.view_layer.update()
    return np.array(obj.matrix_world @ obj.pose.bones[bone].tail)


def _facing_world(obj, chain):
    adopted, face, _ = adoption.describe(obj, chain)
    m = np.array(obj.matrix_world)[:3, :3]
    up = m @ (np.array(obj.data.bones[chain.head].head_local)
              - np.array(obj.data.bones[chain.root].head_local))
    fw = m @ face
    up, fw = up / np.linalg.norm(up), fw / np.linalg.norm(fw)
    return adopted, fw, np.cross(up, fw)  # forward and the character's left, world


def _anatomical_angles(obj, adopted):
    """Per adopted bone: (flexion, lateral bending) from its pose rotation vector."""
    out = {}
    for b in adopted.bones:
        q = obj.pose.bones[b.name].matrix_basis.to_quaternion()
        axis, angle = q.to_axis_angle()
        v = np.array(axis) * (angle if angle <= math.pi else angle - 2 * math.pi)
        out[b.name] = (float(np.dot(v, b.axes["sx"])), float(np.dot(v, b.axes["sz"])))
    return out


@pytest.mark.parametrize("preset", list(RIGS))
def test_a_head_goal_forward_and_sideways_bends_the_adopted_spine(addon, goal, preset):
    make, first = RIGS[preset]
    obj = make()
    bpy.context.view_layer.objects.active = obj
    chain = adoption.find_chain(obj.data)
    assert chain.preset == preset and chain.spine[0] == first
    rest = _evaluated(obj)
    assert bpy.ops.coupled_spine.adopt_armature() == {"FINISHED"}
    adopted, forward, left = _facing_world(obj, chain)
    if preset == "VRM":
        assert forward[1] > 0.99  # detected from the feet, not assumed
    else:
        assert forward[1] < -0.99
    task = goal(obj, chain.head, point="TAIL", recruit_root=chain.spine[0])
    start = _world_tail(obj, chain.head)
    target = start + 0.05 * forward + 0.03 * left
    task.target.location = Vector(target.tolist())
    obj.coupled_spine.solve_iterations = 60
    outcome = armature.solve(obj, bpy.context.evaluated_depsgraph_get(),
                                     bpy.context.scene)
    assert outcome.solved and outcome.problems == [], outcome.problems
    reached = _world_tail(obj, chain.head)  # Blender's own evaluation of the written pose
    assert np.linalg.norm(reached - target) < 1e-3, (reached - target)
    assert np.dot(reached - start, forward) > 0.045 and np.dot(reached - start, left) > 0.025

    # Flexion and lateral bending: one sign per region, and the coupling holds in the pose.
    angles = _anatomical_angles(obj, adopted)
    for region in ("lumbar", "thoracic", "cervical"):
        inside = [b.name for b in adopted.bones[:-1]
                  if b.levels and all(lv[1] == region[0] for lv in b.levels)]
        for k in range(2):
            signs = {np.sign(angles[n][k]) for n in inside if abs(angles[n][k]) > 1e-5}
            assert len(signs) <= 1, (region, k, {n: angles[n] for n in inside})
    rig = description.read_rig(obj)
    q = read_pose(obj, rig)
    assert rig.inequalities and (rig.equalities or len(chain.spine) <= 3)  # 3 regions
    residual = max(abs(sum(c * q[rig.skeleton.dof_index[d]] for d, c in eq.coeffs.items()))
                   for eq in rig.equalities) if rig.equalities else 0.0
    assert residual < 1e-5
    assert all(sum(c * q[rig.skeleton.dof_index[d]] for d, c in ineq.coeffs.items())
               <= ineq.bound + 1e-5 for ineq in rig.inequalities)
    flexions = [angles[n][0] for n in chain.spine]
    assert sum(flexions) > 0.01  # forward is flexion on every rig, whatever the roll

    # Bones outside the recruited chain keep their pose; those not below it stay put.
    moved = {pb.name for pb in obj.pose.bones
             if not np.allclose(np.array(pb.matrix_basis), np.eye(4), atol=1e-7)}
    assert moved <= {*chain.spine, chain.head}
    now = _evaluated(obj)
    base = obj.data.bones[chain.spine[0]]
    for pb in obj.pose.bones:
        below = pb.bone == base or base in pb.bone.parent_recursive
        # Rigify's controls follow each other through constraints: check its lower body.
        lower = any(w in pb.name for w in ("thigh", "shin", "foot", "toe", "hips", "torso"))
        if not below and (preset != "RIGIFY" or lower):
            assert np.allclose(now[pb.name], rest[pb.name], atol=1e-5), pb.name
    if preset == "RIGIFY":  # the deforming spine follows the FK controls
        pose = obj.pose.bones
        assert not np.allclose(now["DEF-spine.004"], rest["DEF-spine.004"], atol=1e-4)
        assert np.allclose(pose["DEF-spine.003"].head, pose["spine_fk.003"].head, atol=1e-5)
        assert np.allclose(pose["DEF-spine.004"].head, pose["neck"].head, atol=1e-5)
        assert np.allclose(now["DEF-spine.006"], now["head"], atol=1e-5)


def _snapshot(obj):
    """Every bone, pose bone and constraint property, custom properties and keyframes."""

    def props(struct):
        out = {}
        for p in struct.bl_rna.properties:
            if p.identifier in ("rna_type",) or p.type == "COLLECTION":
                continue
            value = getattr(struct, p.identifier)
            if p.type == "POINTER":
                value = getattr(value, "name", None) if isinstance(value, bpy.types.ID) \
                    else (props(value) if value is not None and p.identifier == "coupled_spine"
                          else None)
            elif getattr(p, "is_array", False) or (
                    hasattr(value, "__len__") and not isinstance(value, str)):
                value = tuple(np.array(value).ravel().tolist())
            out[p.identifier] = value
        return out

    bpy.context.view_layer.update()  # evaluated values (pose matrices) up to date
    snap = {"obj_keys": sorted(obj.keys()), "data": props(obj.data)}
    snap["settings"] = props(obj.coupled_spine)
    snap["constraints"] = len(obj.data.coupled_spine.constraints)
    for bone in obj.data.bones:
        snap[("bone", bone.name)] = props(bone)
    for pb in obj.pose.bones:
        snap[("pose", pb.name)] = props(pb)
        snap[("custom", pb.name)] = {k: v for k, v in pb.items() if isinstance(v, float | int)}
        snap[("constraints", pb.name)] = [props(c) for c in pb.constraints]
    ad = obj.animation_data
    bag = keyframes.find_channelbag(obj)
    if bag is not None:
        snap["keys"] = sorted((fc.data_path, fc.array_index,
                               tuple(tuple(k.co) for k in fc.keyframe_points))
                              for fc in bag.fcurves)
    drivers = ad.drivers if ad else []
    snap["drivers"] = sorted((d.data_path, d.array_index, d.driver.expression) for d in drivers)
    return snap


@pytest.mark.parametrize("preset", ["RIGIFY_META", "RIGIFY", "MIXAMO", "VRM"])
def test_adopt_then_clear_leaves_the_armature_as_it_was(addon, preset):
    obj = RIGS[preset][0]()
    bpy.context.view_layer.objects.active = obj
    bone = obj.pose.bones[adoption.find_chain(obj.data).spine[-1]]
    bone.rotation_mode = "QUATERNION"
    bone.rotation_quaternion = (0.99, 0.1, 0.0, 0.0)
    bone.keyframe_insert("rotation_quaternion", frame=3)  # a key that must survive
    bone.ik_min_x, bone.use_ik_limit_x, bone.lock_ik_z = -0.3, True, True  # the user's settings
    before = _snapshot(obj)
    assert len(before["keys"]) == 4
    # The posed neck turns with Rigify's follow switches: accepted, to be undone by Clear.
    assert bpy.ops.coupled_spine.adopt_armature(allow_visible_changes=True) == {"FINISHED"}
    during = _snapshot(obj)
    assert during != before and during["constraints"] > 0
    assert bpy.ops.coupled_spine.clear_armature() == {"FINISHED"}
    after = _snapshot(obj)
    changed = [k for k in before if before[k] != after.get(k)]
    assert changed == [] and after.keys() == before.keys(), changed[:5]


def test_limits_and_coupling_are_written_on_the_bones_local_axes(addon):
    obj = _unreal()  # rolled 90 degrees: flexion is about the bones' local Z
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.coupled_spine.adopt_armature(preset="UNREAL") == {"FINISHED"}
    adopted, _, _ = adoption.describe(obj, adoption.find_chain(obj.data))
    for b in adopted.bones[:-1]:
        k = int(np.argmax(np.abs(b.axes["sx"])))
        assert AXES[k] == "Z"
        pb = obj.pose.bones[b.name]
        lo, hi = b.ranges["sx"]
        sign = np.sign(b.axes["sx"][k])
        assert pb.use_ik_limit_z and pb.lock_ik_y == (b.kind == "SWING")
        expect = (lo, hi) if sign > 0 else (-hi, -lo)
        assert np.allclose((pb.ik_min_z, pb.ik_max_z), expect, atol=1e-6)
        assert obj.data.bones[b.name].coupled_spine.kind == b.kind
    assert sum(b.coupled_spine.mass for b in obj.data.bones) > 40
    assert obj.data.coupled_spine.model == "adopted/unreal: masses estimated (de Leva, 75 kg)"


def test_unknown_armatures_and_bad_picks_get_a_message_and_change_nothing(addon):
    obj = _build("Blob", [("a", None, (0, 0, 0), (0, 0, 1)), ("b", "a", (0, 0, 1), (0, 0, 2))])
    before = _snapshot(obj)
    with pytest.raises(RuntimeError, match="Picked Chain"):
        bpy.ops.coupled_spine.adopt_armature()
    with pytest.raises(RuntimeError, match="not below"):
        bpy.ops.coupled_spine.adopt_armature(preset="CHAIN", root_bone="b", tip_bone="a")
    with pytest.raises(RuntimeError, match="no spine bone"):
        bpy.ops.coupled_spine.adopt_armature(preset="CHAIN", root_bone="a", tip_bone="b")
    assert _snapshot(obj) == before
    assert not bpy.ops.coupled_spine.clear_armature.poll()


def test_a_picked_chain_and_the_vroid_names(addon):
    names = ["J_Bip_C_Hips", "J_Bip_C_Spine", "J_Bip_C_Chest", "J_Bip_C_UpperChest",
             "J_Bip_C_Neck", "J_Bip_C_Head"]
    bones = [(n, names[i - 1] if i else None, (0, 0, 1 + 0.12 * i), (0, 0, 1.12 + 0.12 * i))
             for i, n in enumerate(names)]
    obj = _build("VRoid", bones)
    chain = adoption.find_chain(obj.data)
    assert chain.preset == "VRM" and chain.spine == tuple(names[1:-1])
    picked = adoption.find_chain(obj.data, "CHAIN", "J_Bip_C_Spine", "J_Bip_C_Head")
    assert picked.spine == tuple(names[2:-1])
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.coupled_spine.adopt_armature(
        preset="CHAIN", root_bone="J_Bip_C_Spine", tip_bone="J_Bip_C_Head") == {"FINISHED"}
    assert obj.data.bones["J_Bip_C_Chest"].coupled_spine.kind in ("SWING", "SWING_TWIST")
    with pytest.raises(RuntimeError, match="already adopted"):
        bpy.ops.coupled_spine.adopt_armature()


def test_live_solving_baking_and_a_centre_of_mass_goal_on_an_adopted_rig(addon, goal):
    obj = _vrm()
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.coupled_spine.adopt_armature(facing="POS_Y") == {"FINISHED"}
    com = goal(obj, kind="COM", recruit_root="spine", priority=1)
    start = np.array(com.target.location)
    com.target.location = Vector((start + [0.03, 0.0, 0.0]).tolist())
    rig = description.read_rig(obj)
    assert 30 < rig.skeleton.total_mass < 75  # estimated: trunk, head and limbs
    head = goal(obj, "head", point="TAIL", recruit_root="spine", priority=2)
    target = np.array(head.target.location) + [0.0, 0.04, -0.02]
    head.target.keyframe_insert("location", frame=1)
    head.target.location = Vector(target.tolist())
    head.target.keyframe_insert("location", frame=5)
    obj.coupled_spine.iterations = 30
    obj.coupled_spine.enabled = True
    bpy.context.scene.frame_set(5)  # live solving on a frame change
    assert np.linalg.norm(_world_tail(obj, "head") - target) < 1e-3
    q = read_pose(obj, rig)
    centre = rig.skeleton.forward(q).com()
    assert centre[0] - start[0] > 0.0  # moved towards its goal (lower priority)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 5
    assert bpy.ops.coupled_spine.bake() == {"FINISHED"}
    bag = keyframes.find_channelbag(obj)
    paths = {fc.data_path for fc in bag.fcurves}
    assert 'pose.bones["chest"].rotation_quaternion' in paths


def test_an_adopted_rig_is_saved_baked_headless_and_cleared_after_reloading(addon, goal,
                                                                           tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    obj = _mixamo()
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.coupled_spine.adopt_armature() == {"FINISHED"}
    head = goal(obj, "mixamorig:Head", recruit_root="mixamorig:Spine")
    head.target.keyframe_insert("location", frame=1)
    head.target.location += Vector((0.0, -0.04, -0.02))
    head.target.keyframe_insert("location", frame=3)
    src = tmp_path / "adopted.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root))
    proc = subprocess.run([sys.executable, "-m", "coupled_spine_addon", "bake", str(src),
                           "--start", "1", "--end", "3", "--quiet"], capture_output=True,
                          text=True, timeout=300, env=env, cwd=root, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "3 frames (1-3)" in proc.stdout
    bpy.ops.wm.open_mainfile(filepath=str(src))
    obj = bpy.data.objects["Mixamo"]
    bag = keyframes.find_channelbag(obj)
    assert 'pose.bones["mixamorig:Spine1"].rotation_quaternion' in {fc.data_path
                                                                     for fc in bag.fcurves}
    assert adoption.is_adopted(obj) and len(obj.data.coupled_spine.constraints) == 14
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.coupled_spine.clear_armature() == {"FINISHED"}
    assert not adoption.is_adopted(obj) and len(obj.data.coupled_spine.constraints) == 0
    assert obj.data.bones["mixamorig:Spine1"].coupled_spine.kind == "FIXED"
    assert not obj.pose.bones["mixamorig:Spine1"].use_ik_limit_x


@pytest.mark.parametrize("followed", [False, True], ids=["renamed", "renamed-and-followed"])
def test_clear_restores_every_bone_renamed_since_adopting(addon, followed):
    """Rename spine, head and pelvis bones after adopting (and let the live solver follow the
    renames, or not): Clear still puts every bone back as it was."""
    from coupled_spine_addon.bridge import renames

    obj = _mixamo()
    bpy.context.view_layer.objects.active = obj
    before = _snapshot(obj)
    assert bpy.ops.coupled_spine.adopt_armature() == {"FINISHED"}
    new_names = {"mixamorig:Spine1": "chest_renamed", "mixamorig:Head": "head_renamed",
                 "mixamorig:Hips": "hips_renamed", "mixamorig:LeftArm": "arm_renamed"}
    assert obj.data.bones["mixamorig:Spine1"].coupled_spine.kind == "SWING_TWIST"
    for old, new in new_names.items():
        obj.data.bones[old].name = new
    if followed:
        assert renames.follow(obj) == new_names
    assert bpy.ops.coupled_spine.clear_armature() == {"FINISHED"}
    chest = obj.data.bones["chest_renamed"]
    assert chest.coupled_spine.kind != "SWING_TWIST" and chest.coupled_spine.mass == 0.0
    for old, new in new_names.items():
        obj.data.bones[new].name = old
    after = _snapshot(obj)
    changed = [k for k in before if before[k] != after.get(k)]
    assert changed == [] and after.keys() == before.keys(), changed[:5]


def _skin(obj):
    """A mesh skinned to every bone of ``obj``: one vertex at each bone's head and tail."""
    verts, groups = [], []
    for bone in obj.data.bones:
        for point in (bone.head_local, bone.tail_local):
            verts.append(tuple(point))
            groups.append(bone.name)
    mesh = bpy.data.meshes.new(f"{obj.name}_skin")
    mesh.from_pydata(verts, [], [])
    skin = bpy.data.objects.new(mesh.name, mesh)
    bpy.context.scene.collection.objects.link(skin)
    skin.parent = obj
    skin.modifiers.new("Armature", "ARMATURE").object = obj
    for i, name in enumerate(groups):
        group = skin.vertex_groups.get(name) or skin.vertex_groups.new(name=name)
        group.add([i], 1.0, "REPLACE")
    return skin


def _looks(obj, skin):
    """The evaluated world heads and tails of every bone, and world positions of the skin's
    vertices.  (Not the bones' full matrices: on Rigify's face, bones of a centimetre turn by
    2e-5 of float32 noise when the follow switches change, moving their tails 5e-7 m.)"""
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = skin.evaluated_get(depsgraph)
    world = np.array(evaluated.matrix_world)
    co = np.array([tuple(v.co) for v in evaluated.data.vertices])
    verts = co @ world[:3, :3].T + world[:3, 3]
    arm = np.array(obj.matrix_world)
    ends = np.array([(tuple(pb.head), tuple(pb.tail)) for pb in obj.pose.bones]).reshape(-1, 3)
    return ends @ arm[:3, :3].T + arm[:3, 3], verts


def _mixamo_with_head_ik():
    obj = _mixamo()
    target = bpy.data.objects.new("HeadTarget", None)
    bpy.context.scene.collection.objects.link(target)
    target.location = (0.25, -0.3, 1.65)  # the head pulled forward and sideways
    con = obj.pose.bones["mixamorig:Head"].constraints.new("IK")
    con.target, con.chain_count = target, 5
    return obj


def _posed_rigify():
    obj = _generated()
    torso = obj.pose.bones["torso"]
    torso.rotation_mode = "XYZ"
    torso.rotation_euler = (0.2, 0.0, 0.6)
    chest = obj.pose.bones["chest"]
    chest.rotation_mode = "XYZ"
    chest.rotation_euler = (0.3, 0.0, 0.3)
    assert torso["head_follow"] != 1.0 or torso["neck_follow"] != 1.0
    return obj


@pytest.mark.parametrize("make", [_mixamo_with_head_ik, _posed_rigify],
                         ids=["mixamo-with-head-ik", "posed-rigify"])
def test_adopting_changes_nothing_visible_or_says_what_and_lets_the_user_decline(addon, make):
    obj = make()
    skin = _skin(obj)
    bpy.context.view_layer.objects.active = obj
    bones, verts = _looks(obj, skin)
    with pytest.raises(RuntimeError, match=r"adopting would move \d+ bone\(s\).*Allow Visible"):
        bpy.ops.coupled_spine.adopt_armature()  # declined: the default
    assert not adoption.is_adopted(obj)
    bones_after, verts_after = _looks(obj, skin)
    assert np.abs(bones_after - bones).max() < 1e-6
    assert np.abs(verts_after - verts).max() < 1e-6
    bpy.context.scene.frame_set(2)
    assert np.abs(_looks(obj, skin)[1] - verts).max() < 1e-6
    # Accepted: the changes it named happen.
    assert bpy.ops.coupled_spine.adopt_armature(allow_visible_changes=True) == {"FINISHED"}
    assert adoption.is_adopted(obj)
    assert np.abs(_looks(obj, skin)[1] - verts).max() > 1e-3


@pytest.mark.parametrize("preset", list(RIGS))
def test_adopting_alone_moves_no_bone_and_no_vertex(addon, preset):
    obj = RIGS[preset][0]()
    skin = _skin(obj)
    bpy.context.view_layer.objects.active = obj
    bones, verts = _looks(obj, skin)
    assert bpy.ops.coupled_spine.adopt_armature() == {"FINISHED"}
    obj.coupled_spine.enabled = True
    bpy.context.scene.frame_set(2)
    bones_after, verts_after = _looks(obj, skin)
    assert np.abs(bones_after - bones).max() < 1e-6
    assert np.abs(verts_after - verts).max() < 1e-6
