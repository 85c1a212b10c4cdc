"""Property groups: the rig description on bones and armature data, settings and tasks on the
armature object.  Everything the solver needs is stored here (and in Blender's own bone data),
so a saved .blend carries the whole rig.

* ``Bone.coupled_spine``: joint kind, axis, mass and centre of mass of one bone.  Limits and
  locks are Blender's own (Bone properties > Inverse Kinematics).
* ``Armature.coupled_spine``: the coupling, equalities ``sum c*q = value`` and inequalities
  ``sum c*q <= bound``, each coefficient naming a bone and a local rotation axis.
* ``Object.coupled_spine`` (on the armature object): live solving settings, the task list (each
  task bound to a goal empty) and the last solve's report; ``Object.coupled_spine_bake``: the
  last bake's figures.
* ``Object.coupled_spine_path`` (on a goal object): its periodic path (drivers, see
  :mod:`..solving.periodic`).
"""

from __future__ import annotations

import math

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..bridge.channels import AXES, BoneKind
from ..solving import rigwatch
from ..solving.periodic import PLANES, SHAPES, apply_path

KIND_DESCRIPTIONS = {
    BoneKind.FIXED: "Does not move relative to its parent",
    BoneKind.REVOLUTE: "One rotation about its axis (a twist-only vertebra: the bone's Y)",
    BoneKind.SWING: "Flexion-extension and lateral bending (local X and Z), no twist about Y",
    BoneKind.SWING_TWIST: "A swing joint then a twist about the bone's Y: local X, Y, Z",
    BoneKind.BALL: "Free rotation (exponential map)",
    BoneKind.FREE: "A floating root: translation and free rotation",
}

BONE_KIND_ITEMS = [
    (k.value, k.value.replace("_", " ").title(), KIND_DESCRIPTIONS[k]) for k in BoneKind
]
AXIS_ITEMS = [(a, a, f"Rotation about the bone's local {a} axis") for a in AXES]
TASK_KIND_ITEMS = [
    ("POSITION", "Position", "Bring a point of the bone to the goal's location", "EMPTY_AXIS", 0),
    ("ORIENTATION", "Orientation", "Turn the bone to the goal's rotation", "ORIENTATION_GIMBAL", 1),
    ("COM", "Centre of Mass", "Bring the centre of mass over the goal", "PIVOT_MEDIAN", 2),
]
TASK_ICONS = {item[0]: item[3] for item in TASK_KIND_ITEMS}


class CoupledSpineBone(bpy.types.PropertyGroup):
    """The joint(s) one bone stands for."""

    kind: EnumProperty(
        name="Joint",
        items=BONE_KIND_ITEMS,
        default=BoneKind.FIXED.value,
        description="How the bone moves relative to its parent",
        update=rigwatch.changed,
    )
    axis: FloatVectorProperty(
        name="Axis",
        size=3,
        default=(0.0, 1.0, 0.0),
        description="Revolute axis, or the twist axis a swing joint excludes (bone local)",
        update=rigwatch.changed,
    )
    mass: FloatProperty(
        name="Mass", min=0.0, default=0.0, unit="MASS", description="Segment mass (kg)",
        update=rigwatch.changed,
    )
    com: FloatVectorProperty(
        name="Centre of Mass",
        size=3,
        subtype="TRANSLATION",
        unit="LENGTH",
        description="Segment centre of mass in the bone's local frame",
        update=rigwatch.changed,
    )


class CoupledSpineCoefficient(bpy.types.PropertyGroup):
    """One term ``value * (rotation of bone about axis)`` of a coupling constraint."""

    bone: StringProperty(name="Bone", description="The bone whose rotation this term uses",
                         update=rigwatch.changed)
    axis: EnumProperty(name="Axis", items=AXIS_ITEMS, default="X", update=rigwatch.changed)
    value: FloatProperty(name="Coefficient", default=1.0, update=rigwatch.changed)


class CoupledSpineConstraint(bpy.types.PropertyGroup):
    """``sum(coefficients) = rhs`` (equality) or ``<= rhs`` (inequality)."""

    # Every property the solver reads tells the rig watch when it changes (rigwatch.changed).
    name: StringProperty(name="Name", update=rigwatch.changed)
    kind: EnumProperty(
        name="Kind",
        items=[
            ("EQUALITY", "Equality", "Hard coupling: the weighted sum equals the value"),
            ("INEQUALITY", "Inequality", "The weighted sum stays at or below the bound"),
        ],
        default="EQUALITY",
        update=rigwatch.changed,
    )
    rhs: FloatProperty(name="Value", default=0.0, description="Right-hand side (value or bound)",
                       update=rigwatch.changed)
    enabled: BoolProperty(name="Enabled", default=True, update=rigwatch.changed)
    coefficients: CollectionProperty(type=CoupledSpineCoefficient)
    active_coefficient: IntProperty(name="Active Coefficient", default=0)


class CoupledSpineRig(bpy.types.PropertyGroup):
    """On armature data: the coupling and where the rig came from."""

    constraints: CollectionProperty(type=CoupledSpineConstraint)
    active_constraint: IntProperty(name="Active Constraint", default=0)
    model: StringProperty(name="Model", description="The spine model the rig was built from")
    known_bones: StringProperty(
        name="Known Bones",
        description="The bones as last read (name, parent, rest geometry), to follow renames",
    )


def _goal_poll(task, obj) -> bool:
    return obj.type != "ARMATURE"


class CoupledSpineTask(bpy.types.PropertyGroup):
    """One goal: an object the effector bone follows, at a priority level."""

    # Every property a solver is built from tells the rig watch when it changes (live solving
    # keeps the tasks it read: rigwatch.settings_changed); the goal object is read every solve.

    kind: EnumProperty(name="Kind", items=TASK_KIND_ITEMS, default="POSITION",
                       update=rigwatch.settings_changed)
    enabled: BoolProperty(name="Enabled", default=True, update=rigwatch.settings_changed)
    target: PointerProperty(
        name="Goal", type=bpy.types.Object, poll=_goal_poll, description="The goal object"
    )
    bone: StringProperty(name="Bone", description="The effector bone",
                         update=rigwatch.settings_changed)
    point: EnumProperty(
        name="Point",
        items=[
            ("HEAD", "Head", "The bone's head (its joint)"),
            ("TAIL", "Tail", "The bone's tail"),
        ],
        default="TAIL",
        update=rigwatch.settings_changed,
    )
    priority: IntProperty(
        name="Priority", default=1, description="Higher is more important; levels are strict",
        update=rigwatch.settings_changed,
    )
    weight: FloatProperty(
        name="Weight", default=1.0, min=1e-4, soft_max=10.0, description="Weight within its level",
        update=rigwatch.settings_changed,
    )
    recruit_root: StringProperty(
        name="Recruit From",
        description="The bone nearest the root that the task may move (empty: the armature "
        "root, the feet kept where they are unless the armature's Whole Body Follows is on); "
        "joints coupled to the recruited ones are recruited too",
        update=rigwatch.settings_changed,
    )
    com_axes: EnumProperty(
        name="Axes",
        items=[
            ("GROUND", "Ground", "Only the projection on the armature's XY plane"),
            ("ALL", "All", "All three coordinates"),
        ],
        default="GROUND",
        update=rigwatch.settings_changed,
    )


class CoupledSpineLevelError(bpy.types.PropertyGroup):
    priority: IntProperty(name="Priority")
    error: FloatProperty(name="Error", precision=6,
                         description="In Tolerance's units: lengths relative to the character's "
                         "size (those of a 1.75 m character), radians")


def _enabled_update(settings, context) -> None:
    rigwatch.changed()  # live solving starts from the rig as it is now
    if settings.enabled and context.scene is not None:
        context.scene.render.use_lock_interface = True  # frame handlers run during renders


class CoupledSpineSettings(bpy.types.PropertyGroup):
    """On the armature object: live solving, tasks and the last report."""

    enabled: BoolProperty(
        name="Live Solve",
        default=False,
        update=_enabled_update,
        description="Solve on frame change and whenever a goal moves",
    )
    use_coupling: BoolProperty(
        name="Coupling", default=True, description="Enforce the armature's coupling constraints",
        update=rigwatch.settings_changed,
    )
    use_limits: BoolProperty(
        name="Joint Limits", default=True, description="Enforce the bones' IK limits",
        update=rigwatch.settings_changed,
    )
    whole_body: BoolProperty(
        name="Whole Body Follows", default=False,
        description="Off (the default): a goal without its own Recruit From moves the body "
        "above the pelvis, and the feet, the legs holding them, the pelvis and the root stay "
        "where they are (a goal on a foot moves its own leg; feet with goals of their own are "
        "held by them). A centre-of-mass goal moves the whole body, the root with it: give "
        "the feet goals to keep them then. On: a goal may move everything from the "
        "armature's root up to its bone, the root sliding and the feet with it",
        update=rigwatch.settings_changed,
    )
    iterations: IntProperty(
        name="Iterations", default=10, min=1, soft_max=100, max=1000,
        description="At most this many per live frame and per bake frame (a frame goes on "
        "from the last one's pose; the Solve button and the command line's solve: Solve "
        "Iterations)",
    )
    solve_iterations: IntProperty(
        name="Solve Iterations", default=100, min=1, soft_max=200, max=1000,
        description="At most this many per solve of the Solve button and the command line's "
        "solve: a goal out of reach goes on to where it is as close as the goals above let it "
        "and stops there by itself (Min Progress), within 9-35 iterations on the built "
        "humanoid from rest, so this cap is only a safeguard",
    )
    inequality_method: EnumProperty(
        name="Inequalities",
        items=[
            ("EXACT", "Exact", "An active set per priority level with a bounded step: strict "
             "priorities and no jumps at limits and coupling bounds (the default)"),
            ("CLAMPING", "Clamping", "The paper's clamping loop: about half the time per frame, "
             "but it can break priorities and jump where limits and coupling bounds meet"),
        ],
        default="EXACT",
        description="How joint limits and the coupling inequalities are enforced",
        update=rigwatch.settings_changed,
    )
    kernel: EnumProperty(
        name="Solver Path",
        items=[
            ("AUTO", "Compiled Kernel", "The solver's compiled kernel where it loads and passes "
             "its self-check (the default), NumPy where it does not (the sidebar says why)"),
            ("NUMPY", "NumPy", "NumPy always: the same solves to round-off, slower (as the "
             "environment variable COUPLED_SPINE_KERNEL=numpy does for every armature)"),
        ],
        default="AUTO",
        description="Where the solver's kinematics, Jacobians and steps run",
        update=rigwatch.settings_changed,
    )
    damping: FloatProperty(
        name="Damping", default=0.1, min=0.0, soft_max=1.0, precision=3,
        description="Damped least-squares factor, relative to each priority level's own scale "
        "(the same whatever the character's size): higher is steadier near singular poses and "
        "between conflicting goals, lower converges faster",
        update=rigwatch.settings_changed,
    )
    damping_band: FloatProperty(
        name="Damping Band", default=0.0, min=0.0, soft_max=1.0, precision=3,
        description="Damp only the directions the joints move a goal less than this fraction "
        "of the level's scale per radian, fading out towards it: the exact step elsewhere, so "
        "fewer iterations per frame (a full humanoid at 0.2: 2-3.5 instead of 4-5 at a "
        "Tolerance of 0.0001, about 2 instead of 2-3 at a Live Tolerance of 0.001), but "
        "long periodic bakes drift more. 0: damp every direction",
        update=rigwatch.settings_changed,
    )
    tolerance: FloatProperty(
        name="Tolerance", default=1e-4, min=0.0, precision=6,
        description="Bakes and the Solve button stop below this error (live solving: Live "
        "Tolerance). Relative to the character's size: lengths are those of the character "
        "scaled to the add-on's humanoid (1.75 m tall), so 0.0001 is 0.1 mm on a 1.75 m "
        "character, 0.003 mm on a 5 cm one and 5.7 mm on a 100 m one, whatever the armature's "
        "scale; radians for orientation goals",
    )
    live_tolerance: FloatProperty(
        name="Live Tolerance", default=1e-3, min=0.0, precision=6,
        description="Live solving (frame changes, goals moved in the viewport) stops below "
        "this error, relative to the character's size as Tolerance: 0.001 is 1 mm on a 1.75 m "
        "character (1/1750 of its height at any size), less than a pixel of a whole body on "
        "screen, and takes about half the iterations a frame that 0.0001 does. Bakes and the "
        "Solve button use Tolerance",
    )
    min_progress: FloatProperty(
        name="Min Progress", default=0.01, min=0.0, max=0.5, precision=4,
        description="Stop once an iteration improves no priority level's error by more than "
        "this fraction of it (or the next one would not): a goal out of reach then stops "
        "early instead of running every iteration; the Solve button and the command line's "
        "solve go on to where the first priority out of reach is as close as the ones above "
        "let it, then stop (0: always run every iteration)",
    )
    use_posture: BoolProperty(
        name="Posture", default=True,
        description="Lowest priority: pull the joints the goals recruit gently towards a "
        "posture (Posture Target); bones no goal recruits are never moved",
        update=rigwatch.settings_changed,
    )
    posture_target: EnumProperty(
        name="Posture Target",
        items=[
            ("ANIMATION", "Animation", "The pose the animation (keys) or the hand gives the "
             "recruited bones before solving"),
            ("REST", "Rest", "The rest pose"),
        ],
        default="ANIMATION",
        description="What the posture pull draws the recruited joints towards",
        update=rigwatch.settings_changed,
    )
    posture_gain: FloatProperty(name="Posture Gain", default=0.05, min=0.0, max=1.0,
                                update=rigwatch.settings_changed)

    tasks: CollectionProperty(type=CoupledSpineTask)
    active_task: IntProperty(name="Active Task", default=0)

    status: StringProperty(name="Status", default="")
    problems: StringProperty(name="Problems", default="", description="One problem per line")
    last_ms: FloatProperty(name="Solve Time (ms)", precision=2)
    converged: BoolProperty(name="Converged")
    errors: CollectionProperty(type=CoupledSpineLevelError)


# -- the last bake, on the armature object (``Object.coupled_spine_bake``) ----------------------


class CoupledSpineDrift(bpy.types.PropertyGroup):
    value: FloatProperty(name="Drift", precision=5, description="RMS joint distance (rad)")
    max: FloatProperty(name="Max Drift", precision=5, description="Worst frame's distance (rad)")
    change: FloatProperty(
        name="Change", precision=5, description="RMS joint distance to the cycle before (rad)"
    )


class CoupledSpineBakeStatus(bpy.types.PropertyGroup):
    """The last bake of this armature."""

    baked: BoolProperty(name="Baked", default=False)
    frame_start: IntProperty(name="Start")
    frame_end: IntProperty(name="End")
    seconds: FloatProperty(name="Seconds", precision=2)
    frames_per_second: FloatProperty(name="Frames/s", precision=1)
    period: FloatProperty(name="Period", description="Frames per cycle (0: not periodic)")
    errors: StringProperty(name="Final Errors")
    unconverged: IntProperty(name="Frames Not Converged")
    repeated: IntProperty(name="Frames Repeated",
                          description="Frames copied from a settled cycle instead of solved")
    repeat_start: IntProperty(name="First Repeated Frame")
    keys: IntProperty(name="Keys", description="Keys written")
    keys_before_clean: IntProperty(name="Keys Before Clean")
    curves: IntProperty(name="Curves", description="F-curves written")
    cycle_frames: IntProperty(name="Cycle Frames",
                              description="Frames of the one cycle keyed (0: none)")
    cycles_repeated: IntProperty(name="Cycles Repeated",
                                 description="How often Blender plays the keyed cycle again")
    max_angle_error: FloatProperty(
        name="Largest Angle Error", subtype="ANGLE", precision=4,
        description="Worst angle between a keyed bone's rotation and the solved one, measured "
        "by evaluating the keys")
    action: StringProperty(name="Action", description="The action the bake wrote into")
    drift: CollectionProperty(type=CoupledSpineDrift)


class CoupledSpineBakeOptions(bpy.types.PropertyGroup):
    """How the Bake button keys (the panel's settings; the operator takes them)."""

    every_frame: BoolProperty(
        name="Every Frame", default=False,
        description="Key every frame, also once a cycle has settled (else one cycle is keyed "
        "and Blender repeats it)")
    clean: BoolProperty(name="Clean", default=False,
                        description="Drop keys while every baked bone stays within Clean Angle")
    clean_angle: FloatProperty(
        name="Clean Angle", subtype="ANGLE", default=math.radians(0.1), min=0.0,
        soft_max=math.radians(5.0), precision=3,
        description="How far from the solved pose Clean lets each baked bone turn")
    frame_step: IntProperty(name="Frame Step", default=1, min=1, soft_max=10,
                            description="Solve and key every Nth frame, interpolated between")
    new_action: BoolProperty(
        name="New Action", default=False,
        description="Bake into a new action named after the current one and the bake, the "
        "original kept as it was (else into the current action)")


# -- a goal's periodic path, on the goal object (``Object.coupled_spine_path``) ----------------


def _rebuild(self, context):
    obj = self.id_data
    if isinstance(obj, bpy.types.Object):
        apply_path(obj)


class PeriodicPathSettings(bpy.types.PropertyGroup):
    """A goal's periodic path; the object's location is its centre."""

    enabled: BoolProperty(name="Periodic Path", default=False, update=_rebuild)
    shape: EnumProperty(name="Shape", items=SHAPES, default="FIGURE_EIGHT", update=_rebuild)
    plane: EnumProperty(name="Plane", items=PLANES, default="XZ", update=_rebuild)
    size: FloatProperty(name="Size", description="Width of the path along the plane's first axis",
                        default=0.3, min=0.0, soft_max=2.0, unit="LENGTH", update=_rebuild)
    period: FloatProperty(name="Period", description="Frames per cycle", default=48.0,
                          min=1.0, soft_max=1000.0, update=_rebuild)
    phase: FloatProperty(name="Start Frame", description="Frame at which a cycle starts",
                         default=1.0, update=_rebuild)


classes = (
    CoupledSpineBone,
    CoupledSpineCoefficient,
    CoupledSpineConstraint,
    CoupledSpineRig,
    CoupledSpineTask,
    CoupledSpineLevelError,
    CoupledSpineSettings,
    CoupledSpineDrift,
    CoupledSpineBakeStatus,
    CoupledSpineBakeOptions,
    PeriodicPathSettings,
)

#: (owner type, attribute, property group): the pointers the registry adds after the classes.
pointers = (
    (bpy.types.Bone, "coupled_spine", CoupledSpineBone),
    (bpy.types.Armature, "coupled_spine", CoupledSpineRig),
    (bpy.types.Object, "coupled_spine", CoupledSpineSettings),
    (bpy.types.Object, "coupled_spine_bake", CoupledSpineBakeStatus),
    (bpy.types.Object, "coupled_spine_bake_options", CoupledSpineBakeOptions),
    (bpy.types.Object, "coupled_spine_path", PeriodicPathSettings),
)
