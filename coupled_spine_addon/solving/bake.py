"""Baking: solve a frame range in order and key the bones the goals move.

Each frame is solved by the armature's own solving
(:meth:`.armature.ArmatureSolving.bake_frame`: scene -> solver description -> solve -> pose
bones), warm-started from the previous frame's solution, and the pose it writes is recorded.  At
the end every channel of the bones the goals recruit (their coupled joints included) is keyed in
bulk (:mod:`..bridge.keyframes`), so playing the animation back (live solving off) shows the
solved poses.  Every other bone keeps its keys and pose exactly, and so do keys outside the baked
range: the bake reads those bones' animation on every frame (they move the goals' chains too).  A
task whose goal was deleted is skipped and named in the report.  A cancelled or failed bake
restores the keys, the pose and the frame as they were before.

What is keyed (:mod:`.bake_keys`): once a periodic bake has settled (every later frame copies
the frame a period before), the warm-up and **one cycle**, which Blender repeats to the end
(``every_frame`` keys every frame instead); **Clean** (``clean_angle``) drops the keys linear
interpolation does not need for each bone to stay within that angle; a **frame step** solves
and keys every Nth frame, Blender interpolating between.  The bake writes into the current
action, or into a new one named after it (``new_action``), the original left as it was.  The
keys written are evaluated back (``frame_set`` at every solved frame) and the largest angle to
the solved pose is reported.

With periodic goals, the bake also measures **drift** per cycle (:mod:`.bake_report`).  The
last bake's figures are stored on the armature (``obj.coupled_spine_bake``) and drawn in the
panel.

:class:`Baker` does the work one frame at a time, so the operator can run it modally (progress
bar, Esc cancels: :mod:`..ui.operators.bake`) and the command line can print progress;
:func:`bake` runs it to the end.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import bpy
import numpy as np

from ..bridge import keyframes, pose
from ..bridge.goals import goal_problem
from ..solver.skeleton import JointType, SkeletonError
from . import armature, bake_keys, periodic, settling
from .bake_report import ArmatureReport, BakeReport, cycle_change, cycle_drift, store_report

#: How often the first frame is re-solved (each warm-started from the last) to settle.
SETTLE_SOLVES = 20

#: Frames whose recorded values :meth:`_Track.fill` computes at once.
FILL_CHUNK = 1024


class BakeError(RuntimeError):
    """A bake that cannot run or went wrong; the message is one line for the user."""


# ---------------------------------------------------------------------------------------------
# The bake, one frame at a time


def _rotation_prop(pb) -> str:
    return {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(
        pb.rotation_mode, "rotation_euler"
    )


_POSE_PROPS = ("location", "rotation_quaternion", "rotation_euler", "rotation_axis_angle", "scale")


def _pose_values(obj) -> dict[str, dict[str, tuple]]:
    return {pb.name: {p: tuple(getattr(pb, p)) for p in _POSE_PROPS} for pb in obj.pose.bones}


def _set_pose_values(obj, values) -> None:
    for name, props in values.items():
        pb = obj.pose.bones.get(name)
        if pb is not None:
            for p, v in props.items():
                setattr(pb, p, v)


def _animated_bones(obj) -> set[str]:
    """The pose bones whose transform an f-curve or a driver of ``obj`` sets."""
    paths = set()
    bag = keyframes.find_channelbag(obj)
    if bag is not None:
        paths.update(fc.data_path for fc in bag.fcurves)
    if obj.animation_data is not None:
        paths.update(fc.data_path for fc in obj.animation_data.drivers)
    if not paths:
        return set()
    return {
        pb.name for pb in obj.pose.bones
        if any(keyframes.bone_data_path(pb.name, p) in paths for p in keyframes.POSE_PROPERTIES)
    }


class _Track:
    """One armature's bake: its rig, the solved bones and everything recorded per frame."""

    def __init__(self, obj, scene, n_frames: int, period: int | None, cycle_tolerance: float,
                 from_rest: bool, skipped: list[str]):
        self.name = obj.name
        # Read once: a bake does not edit the rig.
        self.plan = armature.solving_of(obj).bake_plan(obj, scene)
        if self.plan.rig is None:
            raise SkeletonError(self.plan.problems[0].removeprefix(f"armature {obj.name!r}: "))
        self.rig = self.plan.rig
        sk = self.rig.skeleton
        moved, problems = self.plan.moved, self.plan.problems
        if not moved.any():
            why = problems[0] if problems else "no goal moves a joint"
            raise BakeError(f"{obj.name}: nothing to bake: {why}")
        self.moved = moved  # per dof: solved (and keyed); the others follow the animation
        self.bones = self.plan.bones
        # Frame by frame the dofs the bake does not solve are read from the animation (when
        # their bones have any), else they hold what the armature shows now.  The posture
        # pull draws the solved ones towards the rest pose (``from_rest``) or the pose before
        # the bake, not towards the keys it replaces: a bake does not depend on old keys.
        self.animated = frozenset(_animated_bones(obj) - self.bones)
        dof_bone = [sk.joints[j].bone_name for j in sk.dof_joint]
        self.animated_dofs = np.array([b in self.animated for b in dof_bone], dtype=bool)
        self.q_before = pose.read_pose(obj, self.rig)
        self.posture_reference = sk.zero() if from_rest else self.q_before
        free = {j.bone_name for j in sk.joints if j.type is JointType.FREE}
        self.props: list[tuple[str, str, int]] = []  # (bone, pose property, width)
        for bone in self.rig.effectors:
            pb = obj.pose.bones.get(bone)
            if bone not in self.bones or pb is None:
                continue
            prop = _rotation_prop(pb)
            self.props.append((bone, prop, keyframes.POSE_PROPERTIES[prop]))
            if bone in free:
                self.props.append((bone, "location", 3))
        # Quaternion values in one array (frames x bones x 4), so that a frame the bake does
        # not show is recorded from its solution in one go; every other value on its own.
        quaternions = [i for i, (_b, p, _w) in enumerate(self.props) if p == "rotation_quaternion"]
        self.quaternions = np.empty((n_frames, len(quaternions), 4))
        self.values = [np.empty((n_frames, w)) for _b, _p, w in self.props]
        for column, i in enumerate(quaternions):
            self.values[i] = self.quaternions[:, column]  # a view
        solved = sk.bone_quaternions(sk.zero())[0]
        self.quaternion_rows = np.array([solved.index(self.props[i][0]) for i in quaternions],
                                        dtype=int)
        self.locations = [(values, bone) for values, (bone, p, _w) in zip(self.values, self.props,
                                                                          strict=True)
                          if p == "location"]
        # Frames are recorded from their solutions (not written to the pose, not read back)
        # when every solved bone is a quaternion bone; the Baker also writes every frame when
        # it bakes several armatures (one's goals may follow another's bones).
        self.write_each_frame = len(quaternions) + len(self.locations) < len(self.props)
        self.q = np.empty((n_frames, len(sk.dof_names)))
        # Frames recorded from their solutions: their values are computed at the end, all in
        # one go (:meth:`fill`).
        self.from_solution = np.zeros(n_frames, dtype=bool)
        self.converged = np.zeros(n_frames, dtype=bool)
        self.copied = np.zeros(n_frames, dtype=bool)  # frame k copies frame k - period
        self.rotational = ~np.asarray(sk.dof_is_linear, dtype=bool)
        self.settling = (  # watching for a settled cycle to repeat
            settling.Settling(period, cycle_tolerance, self.rotational)
            if period and cycle_tolerance > 0.0 else None
        )
        self.report = ArmatureReport(obj.name, skipped=list(skipped),
                                     bones=len({b for b, _p, _w in self.props}))
        self.snapshot = keyframes.KeySnapshot.capture(obj)
        ad = obj.animation_data
        self.action_before = ad.action.name if ad is not None and ad.action else None
        self.slot_before = ad.action_slot_handle if self.action_before else None
        self.fake_user_before = bool(ad.action.use_fake_user) if self.action_before else False
        self.new_action: str | None = None  # the action this bake created, if it made one
        self.pose_before = _pose_values(obj)
        self.live_before = bool(obj.coupled_spine.enabled)

    def animation(self, obj) -> np.ndarray:
        """The configuration the animation gives now (after ``frame_set``) for the dofs the
        bake does not solve; the solved ones hold what the armature showed before."""
        if not self.animated:
            return self.q_before
        now = pose.read_pose(obj, self.rig, self.animated)
        return np.where(self.animated_dofs, now, self.q_before)

    def watched(self, goals: dict, q_now: np.ndarray) -> dict:
        """What must repeat for a frame to copy the one a period before: the goals, and the
        animation of the bones the bake does not solve."""
        if not self.animated:
            return goals
        return {**goals, "\0animation": q_now[self.animated_dofs]}

    def record(self, obj, k: int, q: np.ndarray, written: bool = True) -> None:
        """Record frame ``k``'s solution ``q``: its values read back from the pose bones
        (``written``), or later computed from ``q`` as :func:`..bridge.pose.write_pose` would
        write it (:meth:`fill`)."""
        self.q[k] = q
        if written or k == 0:
            bones = obj.pose.bones
            for values, (bone, prop, _w) in zip(self.values, self.props, strict=True):
                values[k] = getattr(bones[bone], prop)
            return
        self.from_solution[k] = True

    def fill(self) -> None:
        """Compute the values of every frame recorded from its solution, all frames at once
        (quaternion signs as the rotation vectors give them: the keys make them continuous)."""
        sk = self.rig.skeleton
        todo = np.flatnonzero(self.from_solution)
        for start in range(0, len(todo), FILL_CHUNK):  # the temporaries stay small
            frames = todo[start:start + FILL_CHUNK]
            q = self.q[frames]
            if len(self.quaternion_rows):
                self.quaternions[frames] = sk.bone_quaternions(q)[1][:, self.quaternion_rows]
            if self.locations:
                translations = sk.bone_translations(q)
                for values, bone in self.locations:
                    values[frames] = translations[bone] / self.rig.to_solver
        self.from_solution[todo] = False

    def show(self, obj, k: int) -> None:
        """Write frame ``k``'s recorded solution to the pose (the frames a bake does not write
        as it goes)."""
        pose.write_pose(obj, self.rig, self.q[k], self.bones)

    def count(self, outcome) -> None:
        """Add a solve's time in the solver and its iterations to the report."""
        self.report.solver_seconds += 1e-3 * outcome.solve_ms
        self.report.iterations += len(outcome.result.iterations)

    def repeat(self, k: int, frame: int) -> None:
        """Frame ``k`` is frame ``k - period`` again (a settled cycle repeats)."""
        j = k - self.settling.period
        self.q[k] = self.q[j]
        self.converged[k] = self.converged[j]
        self.copied[k] = True
        if self.from_solution[j]:  # its values are computed at the end, from the same q
            self.from_solution[k] = True
        else:
            for values in self.values:
                values[k] = values[j]
        report = self.report
        report.unconverged += not self.converged[k]
        if not report.repeated:
            report.repeat_start, report.settled_within = frame, self.settling.remaining
        report.repeated += 1


class Baker:
    """Bake ``armatures`` over ``start..end`` (inclusive), one :meth:`step` per frame.

    The first frame starts from the rest pose (``from_rest``, so a bake does not depend on
    what the armature showed before; else from the pose at the first frame) and is re-solved
    until it converges (``settle``); every later frame starts from the previous solution.
    With a whole-frame ``period`` (given, or that of the periodic goals), once a cycle has
    settled onto its periodic orbit within ``cycle_tolerance`` radians (see
    :mod:`.settling`), each later frame whose goals are those one period before copies that
    frame's solution instead of solving it; ``cycle_tolerance=0`` solves every frame.
    ``frame_step``: solve and key every Nth frame from ``start``.  ``every_frame``: key every
    solved frame even when a settled cycle could be keyed once.  ``clean_angle`` (radians, 0:
    off): drop keys while each bone stays within it.  ``new_action``: bake into a copy of the
    current action (see :func:`..bridge.keyframes.assign_copy`) instead of into it.
    Construction checks everything it can (range, armatures, tasks, goals) and raises
    :class:`BakeError`; then it turns live solving off for the bake.  Call :meth:`step` until
    it returns ``True``, then :meth:`finish` (keys, drift, report), or :meth:`cancel` at any
    time (everything back as it was).
    """

    def __init__(
        self,
        scene,
        armatures: Sequence,
        start: int,
        end: int,
        *,
        period: float | None = None,
        settle: bool = True,
        keep_live: bool = False,
        from_rest: bool = True,
        cycle_tolerance: float = settling.TOLERANCE,
        frame_step: int = 1,
        every_frame: bool = False,
        clean_angle: float = 0.0,
        new_action: bool = False,
    ):
        if int(start) != start or int(end) != end:
            raise BakeError(f"bad frame range {start}..{end}: frames must be whole numbers")
        start, end = int(start), int(end)
        if end < start:
            raise BakeError(f"bad frame range {start}..{end}: the end is before the start")
        if not armatures:
            raise BakeError("no armature to bake: add a Coupled Spine humanoid first")
        if int(frame_step) != frame_step or frame_step < 1:
            raise BakeError(f"bad frame step {frame_step!r}: key every 1st, 2nd, ... frame")
        if not (math.isfinite(clean_angle) and clean_angle >= 0.0):
            raise BakeError(f"bad clean angle {clean_angle!r}: 0 (keep every key) or a "
                            "positive number of radians")
        self.frame_step = int(frame_step)
        self.every_frame = every_frame
        self.clean_angle = float(clean_angle)
        self.new_action = new_action
        self.scene_name = scene.name
        self.frames = np.arange(start, end + 1, self.frame_step)
        self.start, self.end = start, end
        self.settle = settle
        self.from_rest = from_rest
        self.keep_live = keep_live
        self.frame_before = (scene.frame_current, scene.frame_subframe)
        skipped = {obj.name: check_bakeable(obj, scene) for obj in armatures}
        if period is None or period <= 0:
            goals = {
                t.target
                for obj in armatures
                for t in obj.coupled_spine.tasks
                if t.enabled and t.target is not None and t.target.users_scene
            }
            period = periodic.common_period(goals)
        self.period = period
        if not (math.isfinite(cycle_tolerance) and cycle_tolerance >= 0.0):
            raise BakeError(f"bad cycle tolerance {cycle_tolerance!r}: it must be 0 (solve "
                            "every frame) or a positive number of radians")
        # A cycle can repeat only in whole steps (frames, with a frame step of 1).
        steps = period / self.frame_step if period is not None else None
        whole = steps is not None and steps >= 1 and abs(steps - round(steps)) < 1e-9
        frames = round(steps) if whole else None
        self.period_steps = frames
        try:
            self.tracks = [_Track(obj, scene, len(self.frames), frames, cycle_tolerance,
                                  from_rest, skipped[obj.name]) for obj in armatures]
        except SkeletonError as exc:
            raise BakeError(f"cannot read the rig: {exc}") from None
        if len(self.tracks) > 1:  # one's goals may follow another's bones: show every frame
            for track in self.tracks:
                track.write_each_frame = True
        for obj in armatures:
            obj.coupled_spine.enabled = False  # the bake solves, not the frame handler
        if new_action:
            for track, obj in zip(self.tracks, armatures, strict=True):
                made = keyframes.assign_copy(
                    obj, keyframes.bake_action_name(obj, f"bake {start}-{end}"))
                track.new_action = made.name
        self.k = 0
        self.seconds = 0.0
        self.done = False

    @property
    def scene(self):
        return bpy.data.scenes[self.scene_name]

    @property
    def progress(self) -> float:
        return self.k / len(self.frames)

    def _solve(self, obj, scene, depsgraph, track: _Track, warm: np.ndarray | None,
               reference: np.ndarray, write: bool = True):
        # ``warm``: the previous frame's solution for the solved dofs, the animation for the
        # others (None: start from the pose shown).  ``write``: show the solution in the pose.
        outcome = armature.solving_of(obj).bake_frame(obj, depsgraph, scene, track.plan,
                                                      warm_start=warm, reference=reference,
                                                      write=write)
        if outcome.result is None:
            why = outcome.problems[0] if outcome.problems else "nothing to solve: add a goal"
            raise BakeError(f"{obj.name}, frame {scene.frame_current}: {why}")
        return outcome

    def step(self) -> bool:
        """Solve the next frame; ``True`` when every frame is solved."""
        if self.k >= len(self.frames):
            return True
        t0 = time.perf_counter()
        scene = self.scene
        frame = int(self.frames[self.k])
        scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for track in self.tracks:
            obj = bpy.data.objects[track.name]
            q_now = track.animation(obj)
            watch, same = track.settling, None
            if watch is not None and watch.settled:  # copy the frame a period before?
                goals = armature.solving_of(obj).bake_goals(obj, depsgraph, scene, track.plan)
                same = watch.same_goals(self.k, track.watched(goals, q_now))
                if same:
                    track.repeat(self.k, frame)
                    watch.frame_done(self.k, track.q, same)
                    continue
            # The solved dofs start from the previous frame (the first frame: from the rest
            # pose, or the pose it shows); the others are the animation's.
            if self.k:
                warm = np.where(track.moved, track.q[self.k - 1], q_now)
            else:
                warm = np.where(track.moved, 0.0, q_now) if self.from_rest else None
            reference = track.posture_reference
            # The first frame is written (its settling solves start from the pose), the others
            # only recorded (one write per frame, and Blender evaluating it, saved): see show.
            write = self.k == 0 or track.write_each_frame
            outcome = self._solve(obj, scene, depsgraph, track, warm, reference, write)
            track.count(outcome)
            if self.k == 0 and self.settle:
                for _ in range(SETTLE_SOLVES):
                    if outcome.result.converged:
                        break
                    outcome = self._solve(obj, scene, depsgraph, track, None, reference)
                    track.count(outcome)
            result = outcome.result
            track.record(obj, self.k, result.q, write)
            track.converged[self.k] = result.converged
            track.report.errors = {int(p): float(e) for p, e in result.errors.items()}
            track.report.unconverged += not result.converged
            track.report.problems = list(outcome.problems)
            if watch is not None:
                if same is None:
                    same = watch.same_goals(self.k, track.watched(outcome.goals, q_now))
                watch.frame_done(self.k, track.q, same)
        self.k += 1
        self.seconds += time.perf_counter() - t0
        return self.k >= len(self.frames)

    def show(self) -> None:
        """Show the last frame solved in the pose (a bake writes only some frames as it goes;
        the modal operator calls this before giving the viewport back)."""
        if not self.k:
            return
        for track in self.tracks:
            obj = bpy.data.objects[track.name]
            track.show(obj, self.k - 1)

    def run(self, progress: Callable[[int, int], None] | None = None) -> BakeReport:
        """Step to the end then :meth:`finish`; :meth:`cancel` on any error.

        Args:
            progress: Called with ``(frames solved, frames)`` as the bake goes; None: silent.

        Returns:
            The bake's report.
        """
        try:
            while not self.step():
                if progress is not None:
                    progress(self.k, len(self.frames))
            if progress is not None:
                progress(self.k, len(self.frames))
            return self.finish()
        except BaseException:
            self.cancel()
            raise

    def finish(self) -> BakeReport:
        """Key every solved frame, compute drift, store the report on the armatures."""
        if self.k < len(self.frames):
            raise BakeError("the bake is not finished: step() first")
        t0 = time.perf_counter()
        try:
            for track in self.tracks:
                obj = bpy.data.objects[track.name]
                track.fill()
                self._write_keys(obj, track)
                if track.plan.edited(obj):
                    track.report.problems.insert(
                        0,
                        "the rig, its goals or its settings were edited during the bake: the "
                        "frames were solved with the ones it started with; bake again"
                    )
                if self.period_steps:
                    track.report.drift, track.report.drift_max = cycle_drift(
                        track.q, self.period_steps, track.rotational
                    )
                    track.report.change = cycle_change(
                        track.q, self.period_steps, track.rotational
                    )
            self._measure()
        except BaseException:
            self.cancel()
            raise
        self.seconds += time.perf_counter() - t0
        report = BakeReport(
            self.start,
            self.end,
            len(self.frames),
            self.seconds,
            self.period,
            [t.report for t in self.tracks],
            frame_step=self.frame_step,
        )
        for track in self.tracks:
            obj = bpy.data.objects[track.name]
            store_report(obj, report, track.report)
            obj.coupled_spine.enabled = track.live_before and self.keep_live
        self._restore_frame()
        self.done = True
        return report

    def cancel(self) -> None:
        """Put keys, pose, live solving and frame back as they were before the bake."""
        if self.done:
            return
        # Keys first, then the frame (evaluating the restored keys), then the pose as it was,
        # and live solving last so that going back to the frame does not solve.
        for track in self.tracks:
            if track.name not in bpy.data.objects:
                continue
            if track.new_action is not None:  # the original was never written
                keyframes.assign_back(bpy.data.objects[track.name], track.action_before,
                                      track.slot_before, track.fake_user_before)
            else:
                track.snapshot.restore()
        self._restore_frame()
        for track in self.tracks:
            obj = bpy.data.objects.get(track.name)
            if obj is not None:
                _set_pose_values(obj, track.pose_before)
                obj.coupled_spine.enabled = track.live_before
        self.done = True

    def _write_keys(self, obj, track: _Track) -> None:
        """Key ``track``'s recorded frames into ``obj``'s action: per bone, one cycle when it
        settled (and its curves allow), the keys Clean keeps, the report's counts."""
        frames = self.frames
        span = (float(self.start), float(self.end))
        bag = keyframes.find_channelbag(obj)
        cycle = None if self.every_frame else bake_keys.cycle_start(track.copied,
                                                                     self.period_steps)
        by_bone: dict[str, list[tuple[str, np.ndarray]]] = {}
        for values, (bone, prop, _w) in zip(track.values, track.props, strict=True):
            if prop == "rotation_quaternion":
                path = keyframes.bone_data_path(bone, prop)
                values = keyframes.continuous_quaternions(
                    values, keyframes.value_before(bag, path, 4, float(frames[0])))
            by_bone.setdefault(bone, []).append((prop, values))
        report = track.report
        channels: list[keyframes.Channel] = []
        before = cycled = points = 0
        for bone, tracks in by_bone.items():
            paths = [(keyframes.bone_data_path(bone, prop), i, prop, values)
                     for prop, values in tracks for i in range(values.shape[1])]
            one = cycle is not None and all(keyframes.can_cycle(bag, path, i, *span)
                                            for path, i, _p, _v in paths)
            if one:
                p = self.period_steps
                keyed = np.arange(cycle, cycle + p + 1)
                warm = np.arange(cycle)
            else:
                keyed, warm = np.arange(len(frames)), None
            before += len(keyed) * len(paths)
            if self.clean_angle > 0.0:
                keyed = keyed[bake_keys.kept_keys([(k, v[keyed]) for k, v in tracks],
                                                  self.clean_angle)]
                if warm is not None and len(warm):
                    warm = warm[bake_keys.kept_keys([(k, v[warm]) for k, v in tracks],
                                                    self.clean_angle)]
            for path, i, _prop, values in paths:
                warmup = None if warm is None else (frames[warm], values[warm, i])
                channels.append(keyframes.Channel(path, i, values[keyed, i], bone,
                                                  frames=frames[keyed], warmup=warmup))
            if one:
                cycled += len(paths)
                points += len(warm) * len(paths)
        report.keys = keyframes.write_channels(obj, frames, channels, span=span)
        report.keys_before_clean = before
        report.curves, report.curves_cycled, report.warmup_points = (
            len(channels), cycled, points)
        if cycled:
            report.cycle_frames = self.period_steps * self.frame_step
            report.cycle_start = int(frames[cycle])
            report.cycles_repeated = bake_keys.cycles_repeated(len(frames), cycle,
                                                               self.period_steps)
        ad = obj.animation_data
        report.action = ad.action.name if ad is not None and ad.action else ""

    def _measure(self) -> None:
        """Evaluate the keys written at every solved frame (``frame_set``: Blender's own
        evaluation, modifiers included) and record each armature's largest angle between a
        keyed bone's rotation and the solved one."""
        scene = self.scene
        measured = []
        for track in self.tracks:
            obj = bpy.data.objects[track.name]
            bones = obj.pose.bones
            keyed = [(bones[bone], values, prop)
                     for values, (bone, prop, _w) in zip(track.values, track.props, strict=True)
                     if prop.startswith("rotation")]
            if not keyed:
                continue
            solved = np.stack([_as_quaternions(values, prop, pb.rotation_mode)
                               for pb, values, prop in keyed], axis=1)
            # Quaternion bones read all at once each frame (one foreach_get), the others
            # bone by bone.
            rows = {name: i for i, name in enumerate(bones.keys())}
            quaternion = [b for b, (_pb, _v, prop) in enumerate(keyed)
                          if prop == "rotation_quaternion"]
            columns = np.array([rows[keyed[b][0].name] for b in quaternion], dtype=int)
            others = [(b, pb) for b, (pb, _v, prop) in enumerate(keyed)
                      if prop != "rotation_quaternion"]
            every = np.empty((len(bones), 4), dtype=np.float32)  # one frame's, every bone
            measured.append((track, bones, quaternion, columns, others, solved, every,
                             np.empty_like(solved)))
        for k, frame in enumerate(self.frames):
            scene.frame_set(int(frame))
            for _t, bones, quaternion, columns, others, _s, every, shown in measured:
                if quaternion:
                    bones.foreach_get("rotation_quaternion", every.ravel())
                    shown[k, quaternion] = every[columns]
                for b, pb in others:
                    shown[k, b] = pb.matrix_basis.to_quaternion()
        for track, _b, _q, _c, _o, solved, _e, shown in measured:
            track.report.max_angle_error = float(bake_keys.angle_errors(solved, shown).max())

    def _restore_frame(self) -> None:
        frame, subframe = self.frame_before
        self.scene.frame_set(frame, subframe=subframe)


def _as_quaternions(values: np.ndarray, prop: str, mode: str) -> np.ndarray:
    """Recorded rotations (frames x components) of pose property ``prop`` as quaternions."""
    if prop == "rotation_quaternion":
        return np.asarray(values, dtype=float)
    from mathutils import Euler, Quaternion

    if prop == "rotation_axis_angle":
        return np.array([Quaternion(v[1:], v[0]) for v in values])
    return np.array([Euler(v, mode).to_quaternion() for v in values])


def check_bakeable(obj, scene) -> list[str]:
    """Raise :class:`BakeError` (one line) if ``obj`` cannot be baked in ``scene``; else the
    tasks a bake skips (a deleted or missing goal), one line each.

    Args:
        obj: The armature object.
        scene: The scene the bake runs in.

    Returns:
        One line per task a bake skips (empty if none).
    """
    if obj is None or obj.type != "ARMATURE":
        raise BakeError(f"{getattr(obj, 'name', obj)!r} is not an armature")
    if obj.name not in scene.objects:
        raise BakeError(f"armature {obj.name!r} is not in scene {scene.name!r}")
    tasks = [t for t in obj.coupled_spine.tasks if t.enabled]
    if not tasks:
        raise BakeError(f"armature {obj.name!r} has no enabled goals: add a goal first")
    skipped = []
    for i, t in enumerate(obj.coupled_spine.tasks):
        if not t.enabled:
            continue
        problem = goal_problem(obj.coupled_spine, i, scene)
        if problem is not None:
            skipped.append(f"task {t.name or i + 1!r} skipped: {problem}")
    if len(skipped) == len(tasks):
        raise BakeError(f"armature {obj.name!r}: no goal to bake: {skipped[0]}")
    return skipped


def bakeable_armatures(scene) -> list:
    """The armatures of ``scene`` that have Coupled Spine tasks."""
    return [o for o in scene.objects if o.type == "ARMATURE" and len(o.coupled_spine.tasks)]


def bake(
    scene,
    armatures,
    start: int,
    end: int,
    *,
    period: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    **options,
) -> BakeReport:
    """Bake ``armatures`` over ``start..end`` to the end; see :class:`Baker`.

    Args:
        scene: The scene whose frames are baked.
        armatures: The armature objects.
        start: First frame.
        end: Last frame (inclusive).
        period: Frames per cycle of the goals; None: that of the periodic goals, if any.
        progress: Called with ``(frames solved, frames)``; None: silent.
        **options: The other arguments of :class:`Baker`.

    Returns:
        The bake's report.
    """
    return Baker(scene, armatures, start, end, period=period, **options).run(progress)
