"""Follow bone renames in the bone names the add-on stores.

Blender updates its own references when a bone is renamed (constraints, vertex groups,
animation paths), not the string properties of an add-on: the tasks' effector and recruit
bones and the coupling terms.  The armature data keeps its bones as last read
(``CoupledSpineRig.known_bones``: per bone its name, its parent's position and a digest of its
rest geometry).  A rename keeps a bone's position in ``bones``, its parent and its geometry, so
when the bones are as many as before and every position kept its parent and geometry, each
position whose name changed is a rename, and every stored reference to the old name follows
it.  Anything else (bones added, removed, re-parented or moved) is only recorded: a task on a
bone that no longer exists is then reported, as before.
"""

from __future__ import annotations

import hashlib
import json

import bpy
import numpy as np

_SEP = "\t"  #: the separator of the first stored format (a name with a tab broke it)


def _bones_now(data: bpy.types.Armature) -> list[tuple[str, str, str]]:
    """``(name, parent position, geometry digest)`` per bone, in ``bones`` order."""
    bones = data.bones
    n = len(bones)
    names = list(bones.keys())
    position = {name: str(i) for i, name in enumerate(names)}
    rest = np.empty(n * 16, dtype=np.float32)
    bones.foreach_get("matrix_local", rest)
    lengths = np.empty(n, dtype=np.float32)
    bones.foreach_get("length", lengths)
    rest = rest.reshape(n, 16)
    out = []
    for i, bone in enumerate(bones):
        digest = hashlib.blake2b(rest[i].tobytes() + lengths[i].tobytes(), digest_size=8)
        parent = position[bone.parent.name] if bone.parent is not None else ""
        out.append((names[i], parent, digest.hexdigest()))
    return out


def _encode(bones: list[tuple[str, str, str]]) -> str:
    """JSON: bone names may hold any character (tabs and newlines too)."""
    return json.dumps(bones, ensure_ascii=False, separators=(",", ":"))


def _decode(text: str) -> list[tuple[str, ...]]:
    if not text:
        return []
    if text.startswith("["):
        try:
            return [tuple(b) for b in json.loads(text)]
        except (ValueError, TypeError):
            return []
    return [tuple(line.split(_SEP)) for line in text.splitlines()]  # files saved before


def follow(obj: bpy.types.Object) -> dict[str, str]:
    """Record ``obj``'s bones; if some were renamed since the last call, make every task and
    coupling term naming them use the new names.  Returns the renames (old -> new)."""
    data = obj.data
    if not data.is_editable:  # linked from a library: its bones cannot be renamed here
        return {}
    rig = data.coupled_spine
    now = _bones_now(data)
    before = _decode(rig.known_bones)
    renames: dict[str, str] = {}
    same_shape = len(before) == len(now) and all(
        len(b) == 3 and b[1:] == c[1:] for b, c in zip(before, now, strict=True)
    )
    if same_shape:
        renames = {b[0]: c[0] for b, c in zip(before, now, strict=True) if b[0] != c[0]}
    if renames:
        _rename_references(data, renames)
    text = _encode(now)
    if rig.known_bones != text:
        rig.known_bones = text
    return renames


def bone_shape(data: bpy.types.Armature) -> list[list[str]]:
    """The bones as :func:`names_now` finds them again: ``[name, parent position, geometry
    digest]`` per bone, in ``bones`` order."""
    return [list(b) for b in _bones_now(data)]


def names_now(data: bpy.types.Armature, shape: list) -> dict[str, str]:
    """Each bone name of ``shape`` (from :func:`bone_shape`) -> that bone's name now, for the
    bones renamed since: the bone at the same position with the same parent and geometry, else
    the one bone with that geometry (bones added or removed meanwhile)."""
    now = _bones_now(data)
    names = {b[0] for b in now}
    by_digest: dict[str, list[str]] = {}
    for name, _parent, digest in now:
        by_digest.setdefault(digest, []).append(name)
    out: dict[str, str] = {}
    same_shape = len(shape) == len(now) and all(
        len(b) == 3 and tuple(b[1:]) == c[1:] for b, c in zip(shape, now, strict=True))
    for i, bone in enumerate(shape):
        if len(bone) != 3 or bone[0] in names:
            continue
        if same_shape:
            out[bone[0]] = now[i][0]
        elif len(by_digest.get(bone[2], ())) == 1:
            out[bone[0]] = by_digest[bone[2]][0]
    return out


def _rename_references(data: bpy.types.Armature, renames: dict[str, str]) -> None:
    for con in data.coupled_spine.constraints:
        for term in con.coefficients:
            if term.bone in renames:
                term.bone = renames[term.bone]
    for user in bpy.data.objects:
        if user.data != data or not user.is_editable:
            continue
        for task in user.coupled_spine.tasks:
            if task.bone in renames:
                task.bone = renames[task.bone]
            if task.recruit_root in renames:
                task.recruit_root = renames[task.recruit_root]
