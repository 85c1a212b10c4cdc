"""The coupled spine on an armature the user already has (Rigify, Mixamo, Unreal, VRM, ...).

Adopting finds the spine chain (pelvis to head) by a naming preset or a picked root and tip
bone, asks :func:`solver.body.adoption.adopt_spine` what each spine bone stands for, and writes the
same description a built humanoid carries: ``Bone.coupled_spine`` (joint kind, twist axis,
estimated mass and centre of mass), the pose bones' IK locks and limits, and the coupling
constraints on the armature data.  Deforming and limb bones become ball joints goals may
recruit (their IK limits and locks read as they are), except mechanism bones (``MCH-``,
``ORG-``, ``DEF-``...), bones driven by constraints, bones with every rotation locked and bones
below the head; the rest stay fixed.

Everything adopting changes is recorded first (``Object["coupled_spine_adoption"]``, JSON) and
:func:`clear` puts it back, on each bone however it was renamed since (the record keeps each
bone's parent and rest geometry to find it again).  Rest pose, roll, constraints, drivers and
keys are never touched.
On the rig Rigify generates, the torso's ``neck_follow`` and ``head_follow`` switches are set
to 1 (recorded too): the FK chain is then the plain parent chain the solver models.

Adopting alone changes nothing visible: the evaluated pose is compared before and after, and if
any bone moved (the user's own IK constraints now read the adopted IK locks and limits, or
Rigify's follow switches turn the neck and head of a posed rig), adopting is undone and
:class:`VisibleChangeError` says what moved and why, unless ``allow_visible_changes``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import bpy
import numpy as np

from ..solver.body.adoption import AdoptionError, ChainBone, adopt_spine, limb_mass, limb_segment
from . import renames
from .channels import BoneKind

RECORD = "coupled_spine_adoption"  #: the object custom property holding what adopting changed
_IK_ATTRS = tuple(
    f"{attr}_{axis}" for attr in ("lock_ik", "use_ik_limit", "ik_min", "ik_max") for axis in "xyz"
)
_BONE_PROPS = ("kind", "axis", "mass", "com")
MECHANISM = re.compile(r"^(MCH|ORG|DEF|VIS|WGT|CTRL_?MCH)[-_.]")
RIGIFY_FOLLOW = ("neck_follow", "head_follow")


#: How far a bone's head or tail may move (relative to the rig's size, at least this many world
#: units) before adopting counts as a visible change: float32 evaluation noise only.
VISIBLE = 1e-6


class VisibleChangeError(AdoptionError):
    """Adopting would change how the rig looks before any goal exists (and was undone)."""


@dataclass(frozen=True)
class Preset:
    """A naming convention: the root (pelvis) and tip (head) bones, which bones in between are
    spine bones (None: all), and a bone that must exist to tell it from the others."""

    key: str
    label: str
    root: str
    tip: str
    spine: str | None = None
    requires: str | None = None


PRESETS: tuple[Preset, ...] = (
    Preset("HANIM", "H-Anim", r"^sacroiliac$", r"^skullbase$", r"^v[ltc]\d+$"),
    Preset("RIGIFY", "Rigify (generated rig)", r"^torso$", r"^head$",
           r"^(spine_fk(\.\d{3})?|neck)$", r"^DEF-spine"),
    Preset("RIGIFY_META", "Rigify metarig", r"^spine$", r"^spine\.\d{3}$"),
    Preset("MIXAMO", "Mixamo", r"^(mixamorig\d*:)?Hips$", r"^(mixamorig\d*:)?Head$",
           None, r"^(mixamorig\d*:Spine|(mixamorig\d*:)?Spine1)$"),
    Preset("UNREAL", "Unreal mannequin", r"^pelvis$", r"^head$", None, r"^spine_01$"),
    Preset("MAKEHUMAN", "MakeHuman / MPFB", r"^(root|pelvis)$", r"^head$", None, r"^spine05$"),
    Preset("VRM", "VRM / Unity humanoid / VRoid", r"(?i)^(J_Bip_C_)?hips$",
           r"(?i)^(J_Bip_C_)?head$", None, r"(?i)^(J_Bip_C_)?(spine|chest)$"),
)
PRESET_ITEMS = [
    ("AUTO", "Auto", "Detect the naming convention"),
    *((p.key, p.label, f"Bone names of the {p.label} convention") for p in PRESETS),
    ("CHAIN", "Picked Chain", "The chain from the picked root (pelvis) bone to the tip (head)"),
]
FACING_ITEMS = [
    ("AUTO", "Auto", "From the feet (their bones' direction); -Y if there are none"),
    ("NEG_Y", "-Y", "The character faces the armature's -Y (Blender's front view)"),
    ("POS_Y", "+Y", "The character faces the armature's +Y"),
    ("NEG_X", "-X", "The character faces the armature's -X"),
    ("POS_X", "+X", "The character faces the armature's +X"),
]
_FACINGS = {"NEG_Y": (0, -1, 0), "POS_Y": (0, 1, 0), "NEG_X": (-1, 0, 0), "POS_X": (1, 0, 0)}
HOW_TO_PICK = ("pick the chain: preset 'Picked Chain' with the pelvis bone as Root and the head "
               "bone as Tip (the spine bones are the ones in between)")


@dataclass(frozen=True)
class Chain:
    preset: str
    root: str
    spine: tuple[str, ...]
    head: str


def _depth(bone) -> int:
    return len(bone.parent_recursive)


def _find(bones, pattern: str):
    rx = re.compile(pattern)
    return [b for b in bones if rx.match(b.name)]


def chain_of(bones, preset: Preset) -> Chain | None:
    """The preset's chain in these bones (None: the names do not fit it)."""
    if preset.requires and not _find(bones, preset.requires):
        return None
    for root in _find(bones, preset.root):
        tips = [b for b in _find(bones, preset.tip) if root in b.parent_recursive]
        if tips:
            return _chain(max(tips, key=_depth), root, preset)
    return None


def _chain(tip, root, preset: Preset) -> Chain:
    rx = re.compile(preset.spine) if preset.spine else None
    between = []
    for bone in tip.parent_recursive:
        if bone == root:
            break
        if rx is None or rx.match(bone.name):
            between.append(bone.name)
    return Chain(preset.key, root.name, tuple(reversed(between)), tip.name)


def find_chain(arm, preset: str = "AUTO", root: str = "", tip: str = "") -> Chain:
    """The spine chain of armature data ``arm``; ``AdoptionError`` saying how to pick it."""
    bones = arm.bones
    if preset == "CHAIN":
        missing = [n for n in (root, tip) if n not in bones]
        if not root or not tip or missing:
            raise AdoptionError(f"bone(s) {missing or ['(none)']} not found: {HOW_TO_PICK}")
        if bones[root] not in bones[tip].parent_recursive:
            raise AdoptionError(f"tip {tip!r} is not below root {root!r}: {HOW_TO_PICK}")
        return _chain(bones[tip], bones[root], Preset("CHAIN", "Picked", "", ""))
    for p in PRESETS:
        if preset in ("AUTO", p.key):
            chain = chain_of(bones, p)
            if chain is not None:
                return chain
    if preset != "AUTO":
        label = next(p.label for p in PRESETS if p.key == preset)
        raise AdoptionError(f"the bones do not follow the {label} names: try Auto, or "
                            f"{HOW_TO_PICK}")
    raise AdoptionError(f"no known naming convention (H-Anim, Rigify, Mixamo, Unreal, VRM, "
                        f"MakeHuman) fits {arm.name!r}: {HOW_TO_PICK}")


def _rest(bone) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = np.array(bone.matrix_local, dtype=float)
    return m[:3, 3], m[:3, :3], np.array(bone.tail_local, dtype=float)


def detect_facing(arm, up: np.ndarray) -> tuple[np.ndarray, str]:
    """The character's facing in armature space, from its foot bones (deforming ones first).

    Args:
        arm: The armature data.
        up: The world's up in armature space ``(3,)``.

    Returns:
        ``(facing, note)``: a unit vector ``(3,)`` (``-Y`` without foot bones) and how it was
        found.
    """
    feet = [b for b in arm.bones if re.search(r"(?i)foot|toe", b.name)]
    for group in ([b for b in feet if b.use_deform], feet):
        if not group:
            continue
        v = sum((np.array(b.tail_local) - np.array(b.head_local) for b in group), np.zeros(3))
        v = v - np.dot(v, up) * up
        if np.linalg.norm(v) > 0.3 * sum(b.length for b in group) / len(group):
            return v / np.linalg.norm(v), f"from the foot bones ({len(group)})"
    return np.array([0.0, -1.0, 0.0]), "-Y (no foot bones to tell)"


def describe(obj, chain: Chain, facing: str = "AUTO", body_mass: float = 75.0):
    """What adopting ``chain`` writes: ``(adopted spine, facing vector, facing note)``.

    Args:
        obj: The armature object.
        chain: The spine chain (:func:`find_chain`).
        facing: ``"AUTO"`` (from the feet), ``"NEG_Y"``, ``"POS_Y"``, ``"NEG_X"`` or ``"POS_X"``.
        body_mass: The character's mass (kg), shared out over the segments.
    """
    bones = obj.data.bones
    pelvis, _, _ = _rest(bones[chain.root])
    head_pos, head_R, head_tail = _rest(bones[chain.head])
    up = head_pos - pelvis
    if np.linalg.norm(up) < 1e-9:
        raise AdoptionError(f"head {chain.head!r} sits on pelvis {chain.root!r}: {HOW_TO_PICK}")
    up = up / np.linalg.norm(up)
    if facing == "AUTO":
        face, note = detect_facing(obj.data, up)
    else:
        face, note = np.array(_FACINGS[facing], dtype=float), facing
    spine = [ChainBone(n, *_rest(bones[n])[:2]) for n in chain.spine]
    head = ChainBone(chain.head, head_pos, head_R, head_tail)
    ground = min(float(np.dot(np.array(p) - pelvis, up)) for b in bones
                 for p in (b.head_local, b.tail_local))
    skull = float(np.dot(head_pos - pelvis, up))
    stature = skull - ground if ground < -0.2 * skull else None  # the feet tell the height
    if stature is not None:
        stature /= 0.909  # the skull base at 0.91 of stature (the models' proportions)
    adopted = adopt_spine(pelvis, spine, head, up, face, stature=stature, body_mass=body_mass)
    return adopted, face, note


def _recruitable(obj, name: str, head) -> bool:
    """Whether a bone outside the spine becomes a ball joint goals may recruit: a deforming
    or limb bone that is no mechanism, has no constraints and no locked rotation, and is not
    below the head (face rigs have hundreds of bones; each would cost every solve)."""
    pb = obj.pose.bones[name]
    bone = pb.bone
    return not (MECHANISM.match(name) or len(pb.constraints) or
                (all(pb.lock_rotation) and pb.lock_rotation_w) or head in bone.parent_recursive
                or not (bone.use_deform or limb_segment(name)))


def _bone_values(bone) -> list:
    p = bone.coupled_spine
    return [p.kind, list(p.axis), p.mass, list(p.com)]


def _record(obj, chain: Chain, touched: list[str]) -> dict:
    arm = obj.data
    record = {
        "preset": chain.preset,
        "chain": [chain.root, *chain.spine, chain.head],
        "ik": {n: [getattr(obj.pose.bones[n], a) for a in _IK_ATTRS] for n in touched},
        "bones": {n: _bone_values(arm.bones[n]) for n in touched},
        "known_bones": arm.coupled_spine.known_bones,
        "model": arm.coupled_spine.model,
        "follow": {},
        "shape": renames.bone_shape(arm),  # to find each bone again after renames
    }
    if chain.preset == "RIGIFY":
        torso = obj.pose.bones[chain.root]
        record["follow"] = {k: torso[k] for k in RIGIFY_FOLLOW if k in torso}
    return record


def _evaluated_pose(obj) -> np.ndarray:
    """Every pose bone's evaluated head and tail, world space, (n, 2, 3): what a skin follows."""
    bpy.context.view_layer.update()
    world = np.array(obj.matrix_world, dtype=float)
    points = np.array([(tuple(pb.head), tuple(pb.tail)) for pb in obj.pose.bones], dtype=float)
    return points @ world[:3, :3].T + world[:3, 3]


def _ik_users(obj, touched: set[str]) -> list[str]:
    """The user's IK constraints whose chains hold bones adopting sets IK locks and limits on."""
    out = []
    for pb in obj.pose.bones:
        for con in pb.constraints:
            if con.type != "IK" or con.mute or con.influence == 0.0:
                continue
            chain = [pb, *pb.parent_recursive]
            if not con.use_tail:
                chain = chain[1:]
            if con.chain_count:
                chain = chain[:con.chain_count]
            n = sum(b.name in touched for b in chain)
            if n:
                out.append(f"the IK constraint {con.name!r} on {pb.name!r} would use the "
                           f"adopted IK locks and limits of {n} bone(s)")
    return out


def _visible_changes(obj, chain: Chain, touched: set[str], before: np.ndarray) -> str:
    """What adopting visibly changed (empty: nothing), said for the user."""
    after = _evaluated_pose(obj)
    if after.shape != before.shape:
        return ""
    if not len(before):
        return ""
    size = max(1.0, float(np.ptp(before.reshape(-1, 3), axis=0).max()))
    shift = np.linalg.norm(after - before, axis=2).max(axis=1)
    moved = shift > VISIBLE * size
    if not moved.any():
        return ""
    names = list(obj.pose.bones.keys())
    worst = int(np.argmax(shift))
    causes = _ik_users(obj, touched)
    record = json.loads(obj[RECORD])
    causes += [f"{chain.root}'s {k} would be set from {v:g} to 1"
               for k, v in record["follow"].items() if v != 1.0]
    return (f"adopting would move {int(moved.sum())} bone(s) before any goal "
            f"exists (up to {shift[worst]:.3g} m, {names[worst]!r}): "
            + ("; ".join(causes) or "the adopted IK settings change the evaluated pose"))


def adopt(obj, chain: Chain, facing: str = "AUTO", body_mass: float = 75.0,
          allow_visible_changes: bool = False) -> list[str]:
    """Write the coupled spine of ``chain`` onto ``obj``; notes for the user.  Raises
    ``AdoptionError`` (and changes nothing) if it cannot, :class:`VisibleChangeError` (and changes
    nothing) if adopting would move any bone of the evaluated pose, unless
    ``allow_visible_changes`` (then the notes say what moved).

    Args:
        obj: The armature object.
        chain: The spine chain (:func:`find_chain`).
        facing: ``"AUTO"`` (from the feet), ``"NEG_Y"``, ``"POS_Y"``, ``"NEG_X"`` or ``"POS_X"``.
        body_mass: The character's mass (kg).
        allow_visible_changes: Adopt even if the evaluated pose would move.

    Returns:
        Notes for the user.
    """
    arm = obj.data
    if RECORD in obj:
        raise AdoptionError(f"{obj.name!r} is already adopted: clear it first")
    if len(arm.coupled_spine.constraints):
        raise AdoptionError(f"{obj.name!r} already carries coupled-spine coupling (a built "
                            "humanoid?): it needs no adopting")
    adopted, _, note = describe(obj, chain, facing, body_mass)
    spine_names = {b.name for b in adopted.bones}
    head = arm.bones[chain.head]
    others = [b.name for b in arm.bones
              if b.name not in spine_names and _recruitable(obj, b.name, head)]
    touched = [b.name for b in adopted.bones] + others + [chain.root]
    touched = list(dict.fromkeys(touched))
    record = _record(obj, chain, touched)
    before = _evaluated_pose(obj)
    obj[RECORD] = json.dumps(record)
    try:
        _write(obj, chain, adopted, others)
        visible = _visible_changes(obj, chain, set(touched), before)
        if visible and not allow_visible_changes:
            raise VisibleChangeError(f"{visible}. Nothing was changed; adopt with Allow "
                                     "Visible Changes to accept")
    except BaseException:
        clear(obj)
        bpy.context.view_layer.update()
        raise
    notes = [f"facing {note}", f"masses estimated (de Leva) for a stature of "
             f"{adopted.stature:.3g} (armature units) and {adopted.body_mass:g} kg"]
    if visible:
        notes.append(visible.replace("adopting would move", "adopting moved"))
    for b in adopted.bones[:-1]:
        notes.append(f"{b.name}: {b.levels[0]}..{b.levels[-1]}" if b.levels else
                     f"{b.name}: no level (locked)")
    return notes + list(adopted.warnings)


def _set_ik(pb, ik, locked) -> None:
    for k, axis in enumerate("xyz"):
        setattr(pb, f"lock_ik_{axis}", locked[k])
        setattr(pb, f"use_ik_limit_{axis}", ik[k] is not None)
        if ik[k] is not None:
            setattr(pb, f"ik_min_{axis}", ik[k][0])
            setattr(pb, f"ik_max_{axis}", ik[k][1])


def _write(obj, chain: Chain, adopted, others: list[str]) -> None:
    arm = obj.data
    for b in adopted.bones:
        p = arm.bones[b.name].coupled_spine
        p.kind = b.kind
        p.axis = (0.0, 1.0, 0.0)
        p.mass, p.com = b.mass, b.com
        _set_ik(obj.pose.bones[b.name], b.ik, b.locked)
    mass = adopted.body_mass
    for name in others:
        bone = arm.bones[name]
        bone.coupled_spine.kind = BoneKind.BALL.value
        segment = limb_segment(name)
        if segment is not None:
            m, com = limb_mass(segment, bone.head_local, bone.tail_local, mass)
            R = np.array(bone.matrix_local, dtype=float)
            bone.coupled_spine.mass = m
            bone.coupled_spine.com = R[:3, :3].T @ (com - R[:3, 3])
    root = arm.bones[chain.root]
    R = np.array(root.matrix_local, dtype=float)
    root.coupled_spine.mass = adopted.pelvis_mass
    root.coupled_spine.com = R[:3, :3].T @ (np.array(adopted.pelvis_com) - R[:3, 3])
    store = arm.coupled_spine.constraints
    for c in (*adopted.equalities, *adopted.inequalities):
        item = store.add()
        item.name, item.kind, item.rhs = c.name, c.kind, c.rhs
        for bone, axis, value in c.terms:
            term = item.coefficients.add()
            term.bone, term.axis, term.value = bone, axis, value
    arm.coupled_spine.model = (f"adopted/{chain.preset.lower()}: masses estimated (de Leva, "
                               f"{adopted.body_mass:g} kg)")
    if chain.preset == "RIGIFY":
        torso = obj.pose.bones[chain.root]
        for k in RIGIFY_FOLLOW:
            if k in torso:
                torso[k] = 1.0
    renames.follow(obj)


def is_adopted(obj) -> bool:
    """Whether ``obj`` is an armature a coupled spine was adopted onto."""
    return obj is not None and obj.type == "ARMATURE" and RECORD in obj


def clear(obj) -> None:
    """Remove what adopting wrote and put back what it changed."""
    if RECORD not in obj:
        raise AdoptionError(f"{obj.name!r} was not adopted: nothing to clear")
    record = json.loads(obj[RECORD])
    arm = obj.data
    now = renames.names_now(arm, record.get("shape", []))  # recorded name -> the bone's today
    arm.coupled_spine.constraints.clear()
    arm.coupled_spine.active_constraint = 0
    for name, values in record["ik"].items():
        pb = obj.pose.bones.get(now.get(name, name))
        if pb is None:
            continue
        for attr, value in zip(_IK_ATTRS, values, strict=True):
            setattr(pb, attr, value)
        for attr, value in zip(_BONE_PROPS, record["bones"][name], strict=True):
            setattr(pb.bone.coupled_spine, attr, value)
    torso = obj.pose.bones.get(now.get(record["chain"][0], record["chain"][0]))
    for k, value in record["follow"].items():
        if torso is not None:
            torso[k] = value
    arm.coupled_spine.known_bones = record["known_bones"]
    arm.coupled_spine.model = record["model"]
    del obj[RECORD]
