"""Each live armature's rig inputs, read once and kept until something they come from may have
changed.

Reading an armature's bones, rest frames, IK limits and coupling (:func:`.scene.rig_inputs`)
costs 0.3-0.5 ms, most of it Python per bone and per coupling term; a live frame should not pay
that when nothing changed.  :func:`rig_inputs` returns the kept value while every signal below
says it is still the one Blender would give, and reads (and keeps) it again otherwise:

* the add-on's own rig properties (a bone's joint kind, axis, mass and centre of mass; the
  coupling constraints and their terms) call :func:`changed` from their ``update`` callbacks,
  as do the operators that remove coupling terms (Blender's depsgraph sees none of these:
  measured in docs/benchmarks.md);
* :func:`note_updates` forgets an armature whose object or armature data the depsgraph
  updated (renamed bones, IK limits and locks, leaving Edit Mode, animated rig data), called by
  the frame and depsgraph handlers;
* :func:`forget` is called when an armature is seen in Edit Mode, :func:`clear` on file load,
  undo and redo;
* every call compares a few values read for nothing: the object and its data are the same
  data-blocks (pointers), with as many bones, pose bones and coupling constraints.

The armature's settings and tasks are not kept here: :func:`.solving.structure_key` reads them
every time (a few microseconds).  A script that removes coupling terms with
``coefficients.remove()`` (no property set, no depsgraph update) calls :func:`changed`.
"""

from __future__ import annotations

from . import scene as crossing

_generation = 0  #: bumped by every signal that may concern every armature
_kept: dict[str, tuple] = {}  # object name -> (generation, quick check, RigInputs)
reads = 0  #: how often the rig was read (full reads, kept or not): for tests and benchmarks


def changed(_owner=None, _context=None) -> None:
    """Some rig property of some armature changed: read every rig again (also an ``update``
    callback: Blender passes the property group and the context)."""
    global _generation
    _generation += 1


def forget(name: str) -> None:
    """Read armature object ``name``'s rig again at its next solve."""
    _kept.pop(name, None)


def clear(*_args) -> None:
    """Forget every kept rig (file load, undo, redo, unregister)."""
    _kept.clear()
    changed()


_WATCHED = ("OBJECT", "ARMATURE")


def _quick(obj) -> tuple:
    """Read for nothing: (object pointer, data pointer, bones, pose bones, constraints)."""
    data = obj.data
    return (obj.as_pointer(), data.as_pointer(), len(data.bones), len(obj.pose.bones),
            len(data.coupled_spine.constraints))


def rig_inputs(obj) -> crossing.RigInputs:
    """``obj``'s rig inputs: the kept ones if nothing says they changed, else read again."""
    global reads
    quick = _quick(obj)
    kept = _kept.get(obj.name)
    if kept is not None and kept[0] == _generation and kept[1] == quick:
        return kept[2]
    rig = crossing.rig_inputs(obj)
    reads += 1
    _kept[obj.name] = (_generation, quick, rig)
    return rig


def note_updates(depsgraph) -> None:
    """Forget the kept rigs whose armature object or data ``depsgraph`` has just updated."""
    if not _kept:
        return
    if not (depsgraph.id_type_updated("OBJECT") or depsgraph.id_type_updated("ARMATURE")):
        return
    updated = {u.id.original.as_pointer() for u in depsgraph.updates
               if u.id.id_type in _WATCHED}
    for name in [n for n, kept in _kept.items()
                 if kept[1][0] in updated or kept[1][1] in updated]:
        del _kept[name]
