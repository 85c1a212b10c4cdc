"""Live solving: on every frame change, and whenever a goal (or the armature) changes.

Both handlers are ``@persistent`` (they survive file loads), added once by the add-on's
registry (:data:`HANDLERS`) and removed when it is unregistered (then :func:`stop`).
Writing the pose from a handler triggers another depsgraph update: the re-entrancy guard
ignores nested calls and a live frame (:meth:`.armature.ArmatureSolving.live_frame`) skips
solves where nothing changed, so the echo costs one comparison.

The rig (bones, rest frames, limits, coupling) is read once and kept (:mod:`.rigwatch`): both
handlers pass the depsgraph's updates first (an update of an armature object or its data
forgets that armature's kept rig; on a frame change, where the armature's own animation
updates it every frame, it is checked instead), and undo, redo and file loads forget every one.

Live solves stop at the armature's Live Tolerance (default 1 mm), not its Tolerance (0.1 mm,
for bakes and the Solve operator): about half the iterations a frame.

A live solve that used all its iterations without converging (nor settling on an out-of-reach
goal) is resumed from a timer, a few times a second, until it converges, settles or has had
:data:`RESUMES` more goes: a pose left half-solved when the goal stops moving finishes itself
(in the interface; in the background nothing would run the timer).
"""

from __future__ import annotations

import bpy
import numpy as np
from bpy.app.handlers import persistent

from . import armature

_busy = False

RESUMES = 20  #: at most this many resumed solves after a live solve ran out of iterations
RESUME_INTERVAL = 0.05  #: seconds between resumed solves
_pending: dict[str, int] = {}  # armature name -> resumed solves left
_outcomes: dict[str, armature.Outcome] = {}  # armature name -> its last live solve's outcome


#: ``Object.type`` "ARMATURE" as ``foreach_get`` reads it
_ARMATURE = bpy.types.Object.bl_rna.properties["type"].enum_items["ARMATURE"].value


def live_armatures(scene):
    """The armature objects of ``scene`` with live solving enabled (every object's type read
    in one call: a scene of many objects costs no Python object per object)."""
    objects = scene.objects
    types = np.empty(len(objects), dtype=np.int32)
    objects.foreach_get("type", types)
    found = []
    for i in np.flatnonzero(types == _ARMATURE).tolist():
        obj = objects[i]
        s = obj.coupled_spine
        if s.enabled and s.tasks:
            found.append(obj)
    return found


def _solve_all(scene, depsgraph, armatures) -> None:
    global _busy
    if _busy:
        return
    _busy = True
    try:
        for obj in armatures:
            outcome = armature.live_frame(obj, depsgraph, scene)
            _outcomes[obj.name] = outcome
            _follow_up(obj.name, outcome, fresh=True)
    finally:
        _busy = False


def _unfinished(outcome: armature.Outcome) -> bool:
    """Did the solve stop at its iteration limit, short of converging or settling?"""
    r = outcome.result
    return (outcome.solved and r is not None and bool(r.iterations)
            and not (r.converged or r.settled))


def _follow_up(name: str, outcome: armature.Outcome, fresh: bool) -> None:
    """Schedule (``fresh``: a new solve, so a full budget) or end resuming ``name``."""
    if outcome.skipped:
        return
    if not _unfinished(outcome):
        _pending.pop(name, None)
        return
    if fresh or name not in _pending:
        _pending[name] = RESUMES
    # No timer without an event loop to run it (``blender -b``, the ``bpy`` module, where one
    # left registered also hangs the 4.5 module at exit).  Persistent: a file load does not
    # drop it half-way (``on_load`` clears what it would resume instead).
    if not bpy.app.background and not bpy.app.timers.is_registered(resume_unfinished):
        bpy.app.timers.register(resume_unfinished, first_interval=RESUME_INTERVAL,
                                persistent=True)


def resume_unfinished() -> float | None:
    """Timer: solve each pending armature again from where it stopped; the interval until
    the next go, or ``None`` when nothing is left to finish."""
    global _busy
    if _busy:
        return RESUME_INTERVAL
    scene = bpy.context.scene
    live = {obj.name: obj for obj in live_armatures(scene)} if scene is not None else {}
    depsgraph = bpy.context.evaluated_depsgraph_get() if live else None
    _busy = True
    try:
        for name in list(_pending):
            obj = live.get(name)
            left = _pending.get(name, 0)
            if obj is None or left <= 0:  # deleted, live solving off, or out of goes
                _pending.pop(name, None)
                continue
            _pending[name] = left - 1
            outcome = armature.live_frame(obj, depsgraph, scene, resume=True)
            _outcomes[name] = outcome
            _follow_up(name, outcome, fresh=False)
            if _pending.get(name) == 0:
                _pending.pop(name)
    finally:
        _busy = False
    return RESUME_INTERVAL if _pending else None


def pending() -> dict[str, int]:
    """Armatures whose live solve is still being resumed, and the goes each has left."""
    return dict(_pending)


def last_outcome(name: str) -> armature.Outcome | None:
    """The outcome of armature ``name``'s last live solve (skipped ones included)."""
    return _outcomes.get(name)


@persistent
def on_frame_change(scene, depsgraph=None) -> None:
    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    armature.note_updates(depsgraph, frame_change=True)
    _solve_all(scene, depsgraph, live_armatures(scene))


@persistent
def on_depsgraph_update(scene, depsgraph) -> None:
    armature.note_updates(depsgraph)  # also while busy, and for armatures not live now
    if _busy:
        return
    armatures = live_armatures(scene)
    if not armatures:
        return
    moved, changed = set(), set()
    for update in depsgraph.updates:
        if isinstance(update.id, bpy.types.Object):
            name = update.id.name
            changed.add(name)
            if update.is_updated_transform:
                moved.add(name)
    todo = [
        obj
        for obj in armatures
        if obj.name in changed
        or any(t.target is not None and t.target.name in moved for t in obj.coupled_spine.tasks)
    ]
    if todo:
        _solve_all(scene, depsgraph, todo)


@persistent
def on_load(*_args) -> None:
    _pending.clear()
    _outcomes.clear()
    armature.clear_caches()


@persistent
def on_undo(*_args) -> None:
    """Undo and redo put back older data without telling the add-on what: read rigs again."""
    armature.forget_rigs()


#: (``bpy.app.handlers`` list, function): what the registry adds, and removes again.
HANDLERS = (
    ("frame_change_post", on_frame_change),
    ("depsgraph_update_post", on_depsgraph_update),
    ("load_post", on_load),
    ("undo_post", on_undo),
    ("redo_post", on_undo),
)


def stop() -> None:
    """Stop resuming unfinished solves and forget every outcome and kept solver (the add-on is
    unregistered)."""
    if bpy.app.timers.is_registered(resume_unfinished):
        bpy.app.timers.unregister(resume_unfinished)
    _pending.clear()
    _outcomes.clear()
    armature.clear_caches()
