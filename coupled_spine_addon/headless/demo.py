"""The main demo: a coupled and an uncoupled spine on a long periodic task (the paper's 5.2.2).

Two full humanoids side by side, built by the add-on's own operators: the hands follow a
vertical figure-eight (low priority position goals with a periodic path), the feet stay on the
ground (high priority), the centre of mass stays between the feet (highest priority).  Both
are baked over N cycles in one pass; the drift per cycle (joint-space distance to the first
cycle's posture at the same phase) shows how coupling keeps the spine from wandering.

The set-up is the base condition of the periodic grid (``experiments.grid``,
docs/experiments.md), so that the picture compares what the grid measured: the exact step,
the solver's periodic damping, an eight 0.5 m wide and half as high, 0.4 m in front of and
0.25 m below the T-pose hands, each hand 0.35 m towards the middle (the bar), 30 frames a
cycle, 3 iterations a frame (tolerance 1e-6), no posture task, and the first frame converged
from the rest pose (300 iterations) before the bake.

Writes ``demo.blend`` (the baked scene), ``demo.png`` (Workbench render of both postures after
the last cycle, proxy bodies, spine highlighted) and ``drift.json``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from ..bridge import proxy
from ..solver.body.scenarios import BAR_INSET, EIGHT_CENTRE, EIGHT_SIZE, PERIODIC_DAMPING
from ..solving import armature, bake, bake_report, periodic
from ..solving.build import solver_path
from .common import Progress, save_blend_atomic, say_solver_paths

SPINE_REGIONS = ("lumbar", "thoracic", "cervical")
FEET = (("l_talocrural", "HEAD"), ("l_metatarsophalangeal_2", "TAIL"),
        ("r_talocrural", "HEAD"), ("r_metatarsophalangeal_2", "TAIL"))
HANDS = (("l", "l_radiocarpal"), ("r", "r_radiocarpal"))
#: Figure-eight centre relative to each hand's rest position (x towards the body's middle,
#: -y to the front): the periodic grid's bar, for the add-on's 1.75 m humanoid.
BAR_OFFSET = (BAR_INSET, EIGHT_CENTRE[1], EIGHT_CENTRE[2])
#: The earlier demo's hand offset, which the add-on benchmark's full humanoid still uses
#: (``benchmarks.addon.build_full`` imports it), so that its figures stay comparable.
HAND_OFFSET = (0.45, -0.35, -0.2)
PRIORITY_COM, PRIORITY_FEET, PRIORITY_HANDS = 3, 2, 0
#: The grid's base condition: frames a cycle, iterations a frame and their tolerance, and
#: the iterations that converge the first frame from the rest pose before the bake.
PERIOD, ITERATIONS, TOLERANCE, WARMUP = 30, 3, 1e-6, 300

SPINE_COLOR = (0.95, 0.45, 0.15, 1.0)
BODY_COLOR = (0.72, 0.74, 0.78, 1.0)
HEAD_COLOR = (0.55, 0.6, 0.7, 1.0)


def _select_only(obj) -> None:
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def _run(op, **kwargs) -> None:
    if op(**kwargs) != {"FINISHED"}:
        raise RuntimeError(f"{op.idname_py()} did not finish")


def spine_bones(obj) -> set[str]:
    """The vertebra bones of a humanoid built by the add-on (its region bone collections)."""
    return {b.name for c in obj.data.collections if c.name in SPINE_REGIONS for b in c.bones}


def build_humanoid(label: str, spine: str, x: float, *, size: float, period: int,
                   iterations: int = ITERATIONS):
    """One humanoid with its goals (feet, centre of mass, hands on a figure-eight) and the
    grid's solver settings (``iterations`` a frame).

    Args:
        label: The armature object's name.
        spine: The Add Humanoid operator's ``spine`` value.
        x: Its place along the world X axis, metres.
        size: The figure-eight's width, metres.
        period: Frames per cycle of the figure-eight.
        iterations: Solver iterations per frame.

    Returns:
        The armature object.
    """
    scene = bpy.context.scene
    scene.cursor.location = (x, 0.0, 0.0)
    _run(bpy.ops.coupled_spine.add_humanoid, spine=spine, body="FULL", live=False)
    obj = bpy.context.active_object
    obj.name = label
    settings = obj.coupled_spine
    settings.use_posture = False  # no pull towards the rest pose: it would hide the drift
    settings.inequality_method = "EXACT"
    settings.damping = PERIODIC_DAMPING
    settings.iterations = iterations
    settings.tolerance = TOLERANCE
    settings.min_progress = 0.0  # a fixed count of iterations a frame, as the grid
    for bone, point in FEET:
        _run(bpy.ops.coupled_spine.add_goal, kind="POSITION", bone=bone, point=point,
             priority=PRIORITY_FEET)
    feet = [t.target.location.copy() for t in settings.tasks]
    # The centre of mass stays where it is at rest (over the feet, between them sideways).
    _run(bpy.ops.coupled_spine.add_goal, kind="COM", priority=PRIORITY_COM)
    settings.tasks[-1].target.location.x = sum(f.x for f in feet) / len(feet)
    for side, bone in HANDS:
        _select_only(obj)
        _run(bpy.ops.coupled_spine.add_goal, kind="POSITION", bone=bone, point="TAIL",
             priority=PRIORITY_HANDS)
        goal = settings.tasks[-1].target
        dx = -BAR_OFFSET[0] if side == "l" else BAR_OFFSET[0]
        goal.location += Vector((dx, BAR_OFFSET[1], BAR_OFFSET[2]))
        _select_only(goal)
        _run(bpy.ops.coupled_spine.add_periodic_path, shape="FIGURE_EIGHT", plane="XZ",
             size=size, period=float(period), phase=1.0)
    for task in settings.tasks:
        task.target.name = f"{label}.{task.target.name.removeprefix('Goal.')}"
    _select_only(obj)
    return obj


def _radius(obj):
    spine = spine_bones(obj)

    def radius(bone):
        if bone.name in spine:
            return 0.055, 0.05
        if bone.name == "skullbase":
            return 0.075, 0.085
        if bone.name in ("humanoid_root", "sacroiliac"):
            return 0.1, 0.1
        return proxy.default_radius(bone)

    return radius


def _colour(obj):
    spine = spine_bones(obj)

    def colour(bone):
        if bone.name in spine:
            return SPINE_COLOR
        return HEAD_COLOR if bone.name == "skullbase" else BODY_COLOR

    return colour


def _path_curve(name: str, goal, frames) -> bpy.types.Object:
    """A thin tube along a goal's periodic path, to show it in the render."""
    s = goal.coupled_spine_path
    points = np.array(goal.location) + periodic.path_offsets(s.shape, s.plane, s.size, s.period,
                                                             s.phase, frames)
    curve = bpy.data.curves.new(name, "CURVE")
    curve.dimensions = "3D"
    curve.bevel_depth = 0.006
    spline = curve.splines.new("POLY")
    spline.points.add(len(points) - 1)
    spline.points.foreach_set("co", np.c_[points, np.ones(len(points))].ravel())
    spline.use_cyclic_u = True
    obj = bpy.data.objects.new(name, curve)
    bpy.context.scene.collection.objects.link(obj)
    material = bpy.data.materials.new(name)
    material.diffuse_color = (0.2, 0.45, 0.95, 1.0)
    curve.materials.append(material)
    return obj


def _marker(goal, radius=0.03) -> None:
    mesh = bpy.data.meshes.new(f"{goal.name}.marker")
    rings = 8
    verts, faces = [], []
    for i in range(rings + 1):  # a small UV sphere
        phi = math.pi * i / rings
        for j in range(2 * rings):
            theta = math.pi * j / rings
            verts.append((radius * math.sin(phi) * math.cos(theta),
                          radius * math.sin(phi) * math.sin(theta), radius * math.cos(phi)))
    for i in range(rings):
        for j in range(2 * rings):
            k = (j + 1) % (2 * rings)
            faces.append((i * 2 * rings + j, i * 2 * rings + k, (i + 1) * 2 * rings + k,
                          (i + 1) * 2 * rings + j))
    mesh.from_pydata(verts, [], faces)
    obj = bpy.data.objects.new(mesh.name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = goal
    material = bpy.data.materials.new(mesh.name)
    material.diffuse_color = (0.2, 0.45, 0.95, 1.0)
    mesh.materials.append(material)


def _label(text: str, location, size=0.08) -> None:
    curve = bpy.data.curves.new(f"label.{text}", "FONT")
    curve.body = text
    curve.size = size
    curve.align_x = "CENTER"
    obj = bpy.data.objects.new(curve.name, curve)
    obj.location = location
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0)
    bpy.context.scene.collection.objects.link(obj)
    material = bpy.data.materials.new(curve.name)
    material.diffuse_color = (0.1, 0.1, 0.12, 1.0)
    curve.materials.append(material)


def _stage(scene, xs, resolution) -> None:
    """Ground, camera and Workbench settings for the render."""
    ground = bpy.data.meshes.new("ground")
    half = 3.0
    ground.from_pydata([(-half, -half, 0), (half, -half, 0), (half, half, 0), (-half, half, 0)],
                       [], [(0, 1, 2, 3)])
    ground_obj = bpy.data.objects.new("ground", ground)
    scene.collection.objects.link(ground_obj)
    material = bpy.data.materials.new("ground")
    material.diffuse_color = (0.93, 0.93, 0.9, 1.0)
    ground.materials.append(material)

    cam_data = bpy.data.cameras.new("camera")
    cam_data.lens = 60
    camera = bpy.data.objects.new("camera", cam_data)
    scene.collection.objects.link(camera)
    centre = Vector((0.5 * (xs[0] + xs[1]), 0.0, 0.92))
    direction = Vector((0.75, -1.0, 0.15)).normalized()  # front right: shows a forward lean
    camera.location = centre + 7.2 * direction
    camera.rotation_euler = (centre - camera.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = camera

    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.use_lock_interface = True
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "MATERIAL"
    shading.show_shadows = True
    shading.show_cavity = True
    scene.display.shadow_shift = 0.1
    world = bpy.data.worlds.new("world")
    world.color = (0.98, 0.98, 0.98)
    scene.world = world


def build_scene(*, cycles: int, period: int, spine: str = "8", size: float = EIGHT_SIZE,
                spacing: float = 1.9, iterations: int = ITERATIONS) -> dict:
    """A fresh file with both humanoids (not baked); returns what :func:`run` needs."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, cycles * period
    scene.render.fps = 24
    xs = (-0.5 * spacing, 0.5 * spacing)
    coupled = build_humanoid("Coupled", f"COUPLED{spine}", xs[0], size=size, period=period,
                             iterations=iterations)
    uncoupled = build_humanoid("Uncoupled", f"UNCOUPLED{spine}", xs[1], size=size,
                               period=period, iterations=iterations)
    return {"scene": scene, "armatures": (coupled, uncoupled), "xs": xs}


def _spine_mask(track, obj) -> np.ndarray:
    spine = spine_bones(obj)
    sk = track.rig.skeleton
    return np.array([(sk.joints[j].bone_name in spine) and not sk.dof_is_linear[k]
                     for k, j in enumerate(sk.dof_joint)])


def warm_up(scene, armatures, iterations: int = WARMUP) -> None:
    """Converge the first frame from the rest pose (``iterations`` at most), as the grid does
    before its first cycle; the pose shown is then where the bake starts."""
    scene.frame_set(scene.frame_start)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    for obj in armatures:  # a new humanoid shows its rest pose
        outcome = armature.solve(obj, depsgraph, scene, report=False,
                                         iterations=iterations)
        if outcome.result is None:
            why = outcome.problems[0] if outcome.problems else "nothing to solve"
            raise RuntimeError(f"{obj.name}: the first frame could not be solved: {why}")


def run(out: str, *, cycles: int = 100, period: int = PERIOD, spine: str = "8",
        iterations: int = ITERATIONS, resolution=(1280, 720), quiet: bool = False,
        render: bool = True) -> str:
    """Build, bake, render and save the demo into folder ``out``; return a summary line."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    built = build_scene(cycles=cycles, period=period, spine=spine, iterations=iterations)
    scene, armatures = built["scene"], built["armatures"]
    progress = Progress("demo", quiet)  # the same progress lines as the bake command
    if not quiet:
        say_solver_paths(armatures)
    warm_up(scene, armatures)
    # Every frame solved (no settled cycle repeated): the demo measures the solver's drift;
    # from the converged first frame (not the rest pose), as the grid's cycle 1.
    baker = bake.Baker(scene, list(armatures), 1, cycles * period, period=period,
                       cycle_tolerance=0.0, from_rest=False)
    report = baker.run(progress)

    drift = {"cycles": cycles, "period_frames": period, "frames": report.frames,
             "bake_seconds": report.seconds, "frames_per_second": report.frames_per_second,
             "spine_model": spine, "iterations_per_frame_setting": iterations,
             "set_up": "the periodic grid's base condition (docs/experiments.md): exact step, "
                       f"damping {PERIODIC_DAMPING:g}, eight {EIGHT_SIZE:g} m, "
                       f"{iterations} iterations a frame, no posture task, first frame "
                       f"converged ({WARMUP} iterations)",
             "metric": "drift: per cycle, RMS over the cycle's frames of the joint-space "
                       "distance (radians, rotational dofs) to the posture at the same phase of "
                       "cycle 1; change: the same distance to the cycle before (0 once the "
                       "motion repeats); spine_*: the vertebrae's dofs only",
             "models": {}}
    for track, obj in zip(baker.tracks, armatures, strict=True):
        own = next(a for a in report.armatures if a.name == obj.name)
        mask = _spine_mask(track, obj)
        spine_rms, spine_max = bake_report.cycle_drift(track.q, period, mask)
        drift["models"][obj.name.lower()] = {
            "armature": obj.name, "spine": obj.data.coupled_spine.model,
            "solver": solver_path(obj.coupled_spine),
            "drift_per_cycle": own.drift, "drift_max_per_cycle": own.drift_max,
            "change_per_cycle": bake_report.cycle_change(track.q, period, track.rotational),
            "spine_drift_per_cycle": spine_rms, "spine_drift_max_per_cycle": spine_max,
            "spine_change_per_cycle": bake_report.cycle_change(track.q, period, mask),
            "final_errors": {str(p): e for p, e in own.errors.items()},
            "unconverged_frames": own.unconverged,
        }

    for obj in armatures:
        proxy.build_proxy(obj, color=_colour(obj), radius=_radius(obj))
        hands = [t.target for t in obj.coupled_spine.tasks if t.target.coupled_spine_path.enabled]
        for goal in hands:
            _path_curve(f"{goal.name}.path", goal, np.linspace(0, period, 97)[:-1])
            _marker(goal)
        model = drift["models"][obj.name.lower()]
        _label(f"{obj.name} spine ({obj.data.coupled_spine.model.split('/')[0]})",
               (obj.location.x, 0.0, 1.98))
        _label(f"cycle {cycles}, drift from cycle 1: spine {model['spine_drift_per_cycle'][-1]:.2f}"
               f" rad, whole body {model['drift_per_cycle'][-1]:.2f} rad",
               (obj.location.x, 0.0, 1.87), size=0.06)
    _stage(scene, built["xs"], resolution)
    scene.frame_set(cycles * period)

    if render:
        scene.render.filepath = str((out_dir / "demo.png").resolve())
        bpy.ops.render.render(write_still=True)
    save_blend_atomic(str(out_dir / "demo.blend"))
    (out_dir / "drift.json").write_text(json.dumps(drift, indent=2) + "\n")

    c, u = drift["models"]["coupled"], drift["models"]["uncoupled"]
    return (f"{cycles} cycles of {period} frames, {report.frames} frames baked in "
            f"{report.seconds:.1f} s ({report.frames_per_second:.1f} frames/s, two humanoids); "
            f"last cycle, spine drift / change [rad]: coupled "
            f"{c['spine_drift_per_cycle'][-1]:.3f} / {c['spine_change_per_cycle'][-1]:.4f}, "
            f"uncoupled {u['spine_drift_per_cycle'][-1]:.3f} / "
            f"{u['spine_change_per_cycle'][-1]:.4f}; whole body drift: coupled "
            f"{c['drift_per_cycle'][-1]:.3f}, uncoupled {u['drift_per_cycle'][-1]:.3f}; "
            f"wrote {out_dir}/demo.blend, demo.png, drift.json in "
            f"{time.perf_counter() - t0:.1f} s")
