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

The armature's settings and tasks (what :func:`.solving.structure_key` reads besides the rig)
are kept with the rig by :func:`structure`, read again when the rig is, when a setting or task
property the solver is built from calls :func:`settings_changed` from its ``update`` callback,
or when the tasks' names (their number and order) differ: 0.1-0.2 ms a live frame otherwise.

A script that removes coupling terms with ``coefficients.remove()`` (no property set, no
depsgraph update) calls :func:`changed`; one that reorders unnamed tasks with ``tasks.move()``
calls :func:`settings_changed`.
"""

from __future__ import annotations

from ..bridge import description

_generation = 0  #: bumped by every signal that may concern every armature
_settings_generation = 0  #: bumped by every change of a setting or task the solver reads
_kept: dict[str, tuple] = {}  # object name -> (generation, quick check, RigInputs)
#: object name -> (settings generation, task names, the RigInputs it was read with, structure)
_structures: dict[str, tuple] = {}
reads = 0  #: how often the rig was read (full reads, kept or not): for tests and benchmarks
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


def forget(name: str) -> None:
    """Read armature object ``name``'s rig (and settings) again at its next solve."""
    _kept.pop(name, None)
    _structures.pop(name, None)


def clear(*_args) -> None:
    """Forget every kept rig (file load, undo, redo, unregister)."""
    _kept.clear()
    _structures.clear()
    changed()
    settings_changed()


_WATCHED = ("OBJECT", "ARMATURE")


def _quick(obj) -> tuple:
    """Read for nothing: (object pointer, data pointer, bones, pose bones, constraints)."""
    data = obj.data
    return (obj.as_pointer(), data.as_pointer(), len(data.bones), len(obj.pose.bones),
            len(data.coupled_spine.constraints))


def rig_inputs(obj) -> description.RigInputs:
    """``obj``'s rig inputs: the kept ones if nothing says they changed, else read again."""
    global reads
    quick = _quick(obj)
    kept = _kept.get(obj.name)
    if kept is not None and kept[0] == _generation and kept[1] == quick:
        return kept[2]
    rig = description.rig_inputs(obj)
    reads += 1
    _kept[obj.name] = (_generation, quick, rig)
    return rig


def structure(obj, rig: description.RigInputs, read) -> tuple:
    """``read(obj, rig)`` (:func:`.solving.structure_key`), kept while ``rig`` is the kept
    rig it was read with, no setting or task changed and the tasks have the same names."""
    global structure_reads
    names = tuple(obj.coupled_spine.tasks.keys())  # added, removed, renamed or reordered
    kept = _structures.get(obj.name)
    if (kept is not None and kept[0] == _settings_generation and kept[2] is rig
            and kept[1] == names):
        return kept[3]
    value = read(obj, rig)
    structure_reads += 1
    _structures[obj.name] = (_settings_generation, names, rig, value)
    return value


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
        forget(name)
