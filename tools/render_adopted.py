"""Render Rigify's generated rig, adopted, at rest and bending to a head goal (Workbench,
headless): ``.venv/blender-5.3/bin/python tools/render_adopted.py [docs/adopted_rigify.png]``.

A simple body (one skinned prism per deforming bone of the trunk and limbs) shows what the
``DEF-`` bones do when the FK spine is solved.  Writes one PNG: rest (left), bent (right).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Vector  # noqa: E402

import coupled_spine_addon  # noqa: E402
from coupled_spine_addon.solving import armature  # noqa: E402

BODY = ("DEF-spine", "DEF-pelvis", "DEF-thigh", "DEF-shin", "DEF-foot", "DEF-toe",
        "DEF-shoulder", "DEF-upper_arm", "DEF-forearm", "DEF-hand")
SIDES = 8


def _rig():
    bpy.ops.wm.read_homefile(use_empty=True)
    coupled_spine_addon.register()
    bpy.context.preferences.addons.new().module = "rigify"
    import rigify

    rigify.register()
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    bpy.ops.pose.rigify_generate()
    rig = bpy.context.active_object
    bpy.data.objects.remove(meta)
    return rig


def _radius(name: str, length: float) -> float:
    if name == "DEF-spine.006":
        return 0.1
    if name.startswith("DEF-spine"):
        return 0.13 if name[-1] in "0123" else 0.05
    return min(max(0.22 * length, 0.025), 0.07)


def _body(rig) -> None:
    """One prism per body bone, skinned to it (Armature modifier, one vertex group each)."""
    verts, faces, groups = [], [], []
    for bone in rig.data.bones:
        if not bone.use_deform or not bone.name.startswith(BODY):
            continue
        m = np.array(bone.matrix_local)
        r = _radius(bone.name, bone.length)
        start = len(verts)
        for y in (0.0, bone.length):
            for k in range(SIDES):
                a = 2 * math.pi * k / SIDES
                local = np.array([r * math.cos(a), y, r * math.sin(a) * 0.8, 1.0])
                verts.append(tuple((m @ local)[:3]))
        for k in range(SIDES):
            n = (k + 1) % SIDES
            faces.append((start + k, start + n, start + SIDES + n, start + SIDES + k))
        faces.append(tuple(start + k for k in range(SIDES)))
        faces.append(tuple(start + SIDES + k for k in reversed(range(SIDES))))
        groups.append((bone.name, range(start, start + 2 * SIDES)))
    mesh = bpy.data.meshes.new("body")
    mesh.from_pydata(verts, [], faces)
    body = bpy.data.objects.new("body", mesh)
    bpy.context.scene.collection.objects.link(body)
    for name, indices in groups:
        body.vertex_groups.new(name=name).add(list(indices), 1.0, "REPLACE")
    body.modifiers.new("rig", "ARMATURE").object = rig
    material = bpy.data.materials.new("skin")
    material.diffuse_color = (0.85, 0.62, 0.5, 1.0)
    mesh.materials.append(material)


def _stage(scene) -> None:
    ground = bpy.data.meshes.new("ground")
    ground.from_pydata([(-3, -3, 0), (3, -3, 0), (3, 3, 0), (-3, 3, 0)], [], [(0, 1, 2, 3)])
    scene.collection.objects.link(bpy.data.objects.new("ground", ground))
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    cam.data.lens = 50
    scene.collection.objects.link(cam)
    centre = Vector((0.0, 0.0, 1.05))
    cam.location = centre + 5.2 * Vector((0.75, -1.0, 0.12)).normalized()
    cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 560, 800
    scene.render.image_settings.file_format = "PNG"
    shading = scene.display.shading
    shading.light, shading.color_type = "STUDIO", "MATERIAL"
    shading.show_shadows = True
    world = bpy.data.worlds.new("world")
    world.color = (0.98, 0.98, 0.98)
    scene.world = world


def _render(scene, path: Path) -> np.ndarray:
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(str(path))
    w, h = image.size
    pixels = np.array(image.pixels[:], dtype=np.float32).reshape(h, w, 4)
    bpy.data.images.remove(image)
    return pixels


def main(out: Path) -> None:
    rig = _rig()
    _body(rig)
    scene = bpy.context.scene
    _stage(scene)
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.coupled_spine.adopt_armature() == {"FINISHED"}
    out.parent.mkdir(parents=True, exist_ok=True)
    rest = _render(scene, out.with_suffix(".rest.png"))
    bpy.ops.coupled_spine.add_goal(kind="POSITION", bone="head", point="TAIL",
                                   recruit_root="spine_fk.002")
    task = rig.coupled_spine.tasks[-1]
    task.target.location += Vector((-0.12, -0.35, -0.2))  # to its right, forward and down
    outcome = armature.solve(rig, bpy.context.evaluated_depsgraph_get(), scene)
    print("solve:", rig.coupled_spine.status, outcome.problems)
    bent = _render(scene, out.with_suffix(".bent.png"))
    both = np.concatenate([rest, bent], axis=1)
    h, w = both.shape[:2]
    image = bpy.data.images.new("both", w, h, alpha=True)
    image.pixels[:] = both.ravel()
    image.filepath_raw = str(out)
    image.file_format = "PNG"
    image.save()
    for part in (".rest.png", ".bent.png"):
        out.with_suffix(part).unlink()
    print("wrote", out)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "adopted_rigify.png")
