"""Each live armature's rig inputs, read once and kept until something they come from may have
changed.

Reading an armature's bones, rest frames, IK limits and coupling
(:func:`..bridge.description.rig_inputs`) costs 0.3-0.5 ms, most of it Python per bone and per
coupling term; a live frame should not pay that when nothing changed.
:meth:`KeptRig.rig_inputs` returns the kept value while every signal below says it is still the
one Blender would give, and reads (and keeps) it again otherwise:

* the add-on's own rig properties (a bone's joint kind, axis, mass and centre of mass; the
  coupling constraints and their terms) call :func:`changed` from their ``update`` callbacks,
  as do the operators that remove or move list items (Blender's depsgraph sees none of these);
* :func:`forget_updated` forgets a kept rig whose armature object or data the depsgraph updated
  (renamed bones, IK limits and locks, leaving Edit Mode, animated rig data), called by the
  frame and depsgraph handlers; on a frame change an armature whose animation leaves the
  add-on's settings alone (:func:`..bridge.animated.leaves_settings`: the user's keyed bones,
  drivers of an adopted rig, a moving object) is checked instead, by reading its bones' names,
  its pose bones' IK locks and limits (one call per attribute) and its world scale and up
  again (:meth:`KeptRig.solver_inputs`): animation may drive an IK limit, a script may have
  renamed a bone or set a limit before changing the frame, a moved armature may turn or scale
  its rig;
* :meth:`KeptRig.forget` is called when an armature is seen in Edit Mode, :func:`clear` on
  file load, undo and redo;
* every call compares a few values read for nothing: the object and its data are the same
  data-blocks (pointers), with as many bones, pose bones and coupling constraints.

The armature's settings and tasks (what :func:`..bridge.description.solver_inputs` reads
besides the rig) are kept with the rig by :meth:`KeptRig.solver_inputs`, read again when the
rig is, when a setting or task property the solver is built from calls :func:`settings_changed`
from its ``update`` callback, or when the tasks' names (their number and order) differ:
0.1-0.2 ms a live frame otherwise.

A script that removes coupling terms with ``coefficients.remove()`` (no property set, no
depsgraph update) calls :func:`changed`; one that reorders unnamed tasks with ``tasks.move()``
calls :func:`settings_changed`.
"""

from __future__ import annotations

import numpy as np

from ..bridge import animated, description

_generation = 0  #: bumped by every signal that may concern every armature
_settings_generation = 0  #: bumped by every change of a setting or task the solver reads
reads = 0  #: how often a rig was read (full reads, kept or not): for tests and benchmarks
structure_reads = 0  #: how often the settings and tasks were read (for tests)


def changed(_owner=None, _context=None) -> None:
    """Some rig property of some armature changed: read every rig again (also an ``update``
    callback: Blender passes the property group and the context)."""
    global _generation
    _generation += 1


def settings_changed(_owner=None, _context=None) -> None:
    """Some setting or task the solver is built from changed: read them again (an ``update``
    callback)."""
    global _settings_generation
    _settings_generation += 1


def clear(*_args) -> None:
    """Every kept rig, setting and task is to be read again (file load, undo, redo)."""
    changed()
    settings_changed()


_WATCHED = ("OBJECT", "ARMATURE")


def forget_updated(kept: list[KeptRig], depsgraph, frame_change: bool = False) -> None:
    """Forget those of the ``kept`` rigs whose armature object or data ``depsgraph`` has just
    updated; on a ``frame_change`` mark them to be checked instead (:meth:`KeptRig.updated`)."""
    kept = [k for k in kept if k.rig is not None]
    if not kept:
        return
    if not (depsgraph.id_type_updated("OBJECT") or depsgraph.id_type_updated("ARMATURE")):
        return
    updated = {u.id.original.as_pointer() for u in depsgraph.updates
               if u.id.id_type in _WATCHED}
    for k in kept:
        if k.rig[1][0] in updated or k.rig[1][1] in updated:
            if frame_change:
                k.updated = True
            else:
                k.forget()


def _quick(obj) -> tuple:
    """Read for nothing: (object pointer, data pointer, bones, pose bones, constraints)."""
    data = obj.data
    return (obj.as_pointer(), data.as_pointer(), len(data.bones), len(obj.pose.bones),
            len(data.coupled_spine.constraints))


class KeptRig:
    """One armature's rig inputs and solver inputs, kept while no signal says they changed."""

    def __init__(self) -> None:
        self.rig: tuple | None = None  #: (generation, quick check, RigInputs)
        #: (settings generation, task names, the RigInputs it was read with, solver inputs)
        self.structure: tuple | None = None
        #: a frame change updated the armature: check (or forget) what is kept at the next solve
        self.updated = False

    def forget(self) -> None:
        """Read the rig (and the settings) again at the next solve."""
        self.rig = self.structure = None
        self.updated = False

    def _check_updated(self, obj) -> None:
        """After a frame change updated ``obj``: keep its rig and settings if its animation
        leaves the add-on's settings alone and its bones' names, IK locks and limits, world
        scale and up are as kept; else forget them."""
        self.updated = False
        kept, structure = self.rig, self.structure
        if kept is None:
            return
        rig = kept[2]
        key = None if structure is None else structure[3][0]
        if not (animated.leaves_settings(obj)
                and tuple(obj.data.bones.keys()) == rig.names  # no bone renamed
                and np.array_equal(description.pose_ik(obj, rig.names), rig.ik)
                and (key is None or (description.armature_unit(obj) == key[3]
                                     and description.world_up(obj) == key[4]))):
            self.forget()

    def rig_inputs(self, obj) -> description.RigInputs:
        """``obj``'s rig inputs: the kept ones if nothing says they changed, else read again."""
        global reads
        if self.updated:
            self._check_updated(obj)
        quick = _quick(obj)
        kept = self.rig
        if kept is not None and kept[0] == _generation and kept[1] == quick:
            return kept[2]
        rig = description.rig_inputs(obj)
        reads += 1
        self.rig = (_generation, quick, rig)
        return rig

    def solver_inputs(self, obj) -> tuple:
        """:func:`..bridge.description.solver_inputs` of ``obj``, kept while its rig inputs are
        the kept ones they were read with, no setting or task changed and the tasks have the
        same names."""
        global structure_reads
        rig = self.rig_inputs(obj)
        names = tuple(obj.coupled_spine.tasks.keys())  # added, removed, renamed or reordered
        kept = self.structure
        if (kept is not None and kept[0] == _settings_generation and kept[2] is rig
                and kept[1] == names):
            return kept[3]
        value = description.solver_inputs(obj, rig)
        structure_reads += 1
        self.structure = (_settings_generation, names, rig, value)
        return value
