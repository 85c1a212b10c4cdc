"""What an armature's animation can change: whether any F-curve or driver acting on the
armature object or its data drives one of the add-on's own properties (the settings, tasks,
bone kinds and coupling constraints the solver is built from, which change by no other signal
when animated).  Everything else the rig is read from and animation can reach (the pose
bones' IK locks and limits, the object's transform) is compared directly by the rig watch.

Walking the F-curves costs Python per curve, so the answer is kept per *signature* (the
animation data, its actions, their F-curve counts, the NLA strips, the drivers), read in a few
calls each time: a key inserted on another property adds a curve and changes it.

Nothing here keeps a Python reference to Blender data: every function takes the object again.
"""

from __future__ import annotations

import re

#: The add-on's own properties (``coupled_spine`` on the object, its data and its bones).
SETTINGS = re.compile(r"(^|\.)coupled_spine(\.|\[|$)")

_KEPT = 64  #: signatures remembered
_answers: dict[tuple, bool] = {}


def _actions(animation_data) -> list:
    """The actions an animation data plays: its own and its NLA strips'."""
    actions = [animation_data.action]
    for track in animation_data.nla_tracks:
        actions.extend(strip.action for strip in track.strips)
    return [a for a in actions if a is not None]


def _curve_groups(action) -> list:
    """The F-curve collections of ``action``: every channelbag of every slot (layered actions,
    Blender 4.4 and later), or the action's own (older actions)."""
    layers = getattr(action, "layers", None)
    if layers is None:
        return [action.fcurves]
    return [bag.fcurves for layer in layers for strip in layer.strips
            for bag in getattr(strip, "channelbags", ())]


def _signature(ids) -> tuple:
    parts = []
    for block in ids:
        data = block.animation_data
        if data is None:
            parts.append(0)
            continue
        actions = _actions(data)
        parts.append((data.as_pointer(), len(data.drivers),
                      tuple((a.as_pointer(), tuple(len(c) for c in _curve_groups(a)))
                            for a in actions)))
    return tuple(parts)


def _paths(ids):
    for block in ids:
        data = block.animation_data
        if data is None:
            continue
        for curve in data.drivers:
            yield curve.data_path
        for action in _actions(data):
            for curves in _curve_groups(action):
                for curve in curves:
                    yield curve.data_path


def leaves_settings(obj) -> bool:
    """Does the animation of armature object ``obj`` and of its data (actions, NLA strips,
    drivers) leave the add-on's own properties alone?  False whenever it drives one, or its
    layout is not understood."""
    ids = (obj, obj.data)
    try:
        signature = _signature(ids)
    except (AttributeError, TypeError):
        return False
    answer = _answers.get(signature)
    if answer is None:
        try:
            answer = not any(SETTINGS.search(p) for p in _paths(ids))
        except (AttributeError, TypeError):
            answer = False
        if len(_answers) >= _KEPT:
            _answers.clear()
        _answers[signature] = answer
    return answer
