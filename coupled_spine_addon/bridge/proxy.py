"""A simple proxy body: one tapered prism per deforming bone, skinned to that bone.

Something to look at and to render (the demo renders it with Workbench): each bone gets a
prism from its head to its tail, its vertices in a vertex group named after the bone with
weight 1, and an Armature modifier moves the mesh with the pose.  The mesh is parented to the
armature with its vertices in armature space, so it follows the armature's object transform.
"""

from __future__ import annotations

from collections.abc import Callable

import bpy
import numpy as np

PROXY_TAG = "coupled_spine_proxy"  #: ID property on the proxy: the name of its armature

Color = tuple[float, float, float, float]


def default_radius(bone: bpy.types.Bone) -> tuple[float, float]:
    """Head and tail radii of a bone's prism: a fraction of its length, within sane bounds."""
    r = float(np.clip(0.2 * bone.length, 0.012, 0.06))
    return r, 0.75 * r


def _prism(head, tail, x_axis, z_axis, r_head, r_tail, sides):
    angles = 2.0 * np.pi * np.arange(sides) / sides
    ring = np.cos(angles)[:, None] * x_axis + np.sin(angles)[:, None] * z_axis
    return np.concatenate([head + r_head * ring, tail + r_tail * ring])


def find_proxy(armature: bpy.types.Object) -> bpy.types.Object | None:
    """The proxy body built for ``armature``, if any."""
    for obj in bpy.data.objects:
        if obj.get(PROXY_TAG) == armature.name and obj.type == "MESH":
            return obj
    return None


def remove_proxy(armature: bpy.types.Object) -> None:
    """Delete ``armature``'s proxy body and its mesh."""
    obj = find_proxy(armature)
    if obj is not None:
        mesh = obj.data
        bpy.data.objects.remove(obj)
        if mesh.users == 0:
            bpy.data.meshes.remove(mesh)


def build_proxy(armature: bpy.types.Object, *, sides: int = 8,
                radius: Callable[[bpy.types.Bone], tuple[float, float]] = default_radius,
                color: Callable[[bpy.types.Bone], Color] | None = None,
                name: str | None = None) -> bpy.types.Object:
    """Build (or rebuild) the proxy body of ``armature``; return the mesh object.

    ``radius(bone) -> (head, tail)`` sizes each prism, ``color(bone) -> RGBA`` gives each bone
    a material colour (bones of the same colour share a material).  The body is linked into
    the armature's collections.

    Args:
        armature: The armature object (``TypeError`` if not one; ``ValueError`` without
            deforming bones).
        sides: Sides of each bone's prism, at least 3.
        radius: ``bone -> (head, tail)`` radii, armature units.
        color: ``bone -> RGBA``, or None for no materials.
        name: The mesh's name; None: ``"<armature>.proxy"``.
    """
    if armature.type != "ARMATURE":
        raise TypeError(f"{armature.name} is not an armature")
    if sides < 3:
        raise ValueError("sides must be at least 3")
    remove_proxy(armature)
    bones = [b for b in armature.data.bones if b.use_deform and b.length > 1e-6]
    if not bones:
        raise ValueError(f"{armature.name} has no deforming bones")

    verts, faces, face_bone = [], [], []
    for b, bone in enumerate(bones):
        frame = np.array(bone.matrix_local)  # armature space: columns are the bone's axes
        r_head, r_tail = radius(bone)
        base = b * 2 * sides
        verts.append(_prism(np.array(bone.head_local), np.array(bone.tail_local),
                            frame[:3, 0], frame[:3, 2], r_head, r_tail, sides))
        for i in range(sides):
            j = (i + 1) % sides
            faces.append((base + i, base + j, base + sides + j, base + sides + i))
        faces.append(tuple(base + i for i in reversed(range(sides))))
        faces.append(tuple(base + sides + i for i in range(sides)))
        face_bone.extend([b] * (sides + 2))

    mesh = bpy.data.meshes.new(name or f"{armature.name}.proxy")
    mesh.from_pydata(np.concatenate(verts).tolist(), [], faces)
    mesh.validate()
    mesh.update()

    obj = bpy.data.objects.new(mesh.name, mesh)
    obj[PROXY_TAG] = armature.name
    for collection in armature.users_collection:
        collection.objects.link(obj)
    obj.parent = armature
    obj.matrix_parent_inverse.identity()

    for b, bone in enumerate(bones):
        group = obj.vertex_groups.new(name=bone.name)
        group.add(list(range(b * 2 * sides, (b + 1) * 2 * sides)), 1.0, "REPLACE")
    modifier = obj.modifiers.new("Armature", "ARMATURE")
    modifier.object = armature
    modifier.use_vertex_groups = True
    modifier.use_bone_envelopes = False

    if color is not None:
        slots: dict[Color, int] = {}
        indices = np.empty(len(faces), dtype=np.int32)
        for b, bone in enumerate(bones):
            rgba = tuple(float(c) for c in color(bone))
            if rgba not in slots:
                material = bpy.data.materials.new(f"{obj.name}.{len(slots)}")
                material.diffuse_color = rgba
                mesh.materials.append(material)
                slots[rgba] = len(slots)
            indices[np.asarray(face_bone) == b] = slots[rgba]
        mesh.polygons.foreach_set("material_index", indices)
        mesh.update()
    return obj
