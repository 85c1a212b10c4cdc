"""What an armature's animation can change: whether every F-curve and driver acting on the
armature object and its data animates a transform (a pose bone's or the object's) and nothing
the solver is built from (IK limits, coupling, the add-on's settings and tasks).

Walking the F-curves costs Python per curve, so the answer is kept per *signature* (the
animation data, its actions, their F-curve counts, the NLA strips, the drivers), read in a few
calls each time: a key inserted on another property adds a curve and changes it.

Nothing here keeps a Python reference to Blender data: every function takes the object again.
"""

from __future__ import annotations

import re

#: A data path that animation may change without touching what the solver is built from.
TRANSFORM = re.compile(
    r'(pose\.bones\[".*"\]\.)?(delta_)?'
    r"(location|rotation_quaternion|rotation_euler|rotation_axis_angle|scale)"
)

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


def transforms_only(obj) -> bool:
    """Does the animation of armature object ``obj`` and of its data (actions, NLA strips,
    drivers) change transforms only (or nothing)?  False whenever it could change anything
    else, or its layout is not understood."""
    ids = (obj, obj.data)
    try:
        signature = _signature(ids)
    except (AttributeError, TypeError):
        return False
    answer = _answers.get(signature)
    if answer is None:
        try:
            answer = all(TRANSFORM.fullmatch(p) for p in _paths(ids))
        except (AttributeError, TypeError):
            answer = False
        if len(_answers) >= _KEPT:
            _answers.clear()
        _answers[signature] = answer
    return answer
