"""Bulk keyframe writing into an object's (slotted) action.

Baking writes a value per frame for many channels at once.  ``keyframe_insert`` per key is far
too slow for that, so every channel is written in one go: ``keyframe_points.add`` then
``foreach_set`` of every keyframe attribute, then one ``FCurve.update``.

Blender 4.4 introduced layered actions (slots, layers, strips, channelbags) and 5.0 removed the
legacy ``Action.fcurves``; everything here goes through the channelbag of the object's assigned
slot, which exists on 4.5 and on 5.x.

* :func:`write_channels` writes plain ``(data_path, index) -> values`` channels over a frame
  range: keys inside the range are replaced, keys outside it are kept untouched.  A channel
  can be written as one **cycle** that Blender repeats: keys on one cycle, a Cycles modifier,
  and the frames before the cycle (its warm-up) as the points of an Envelope modifier, which
  sets the curve's value exactly there (a Cycles modifier repeats every key of its curve, so
  warm-up keys would be repeated with the cycle).
* :func:`write_pose_keys` is the pose-bone front end (``location``, ``rotation_quaternion``,
  ``rotation_euler``, ``scale``) that keeps quaternion signs continuous.
* :class:`KeySnapshot` records every channel of an object's slot (keys and modifiers) and puts
  it back exactly, so a cancelled bake leaves the keys as they were.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import bpy
import numpy as np

#: Half-width around the baked range's end frames inside which existing keys are replaced.
FRAME_EPS = 1e-4

#: Every per-key attribute, with its numpy dtype and number of components.  Enumerations round
#: trip through ``foreach_get``/``foreach_set`` as integers.
_KEY_ATTRS: tuple[tuple[str, type, int], ...] = (
    ("co", np.float32, 2),
    ("handle_left", np.float32, 2),
    ("handle_right", np.float32, 2),
    ("handle_left_type", np.int32, 1),
    ("handle_right_type", np.int32, 1),
    ("interpolation", np.int32, 1),
    ("easing", np.int32, 1),
    ("type", np.int32, 1),
    ("amplitude", np.float32, 1),
    ("back", np.float32, 1),
    ("period", np.float32, 1),
    ("select_control_point", bool, 1),
    ("select_left_handle", bool, 1),
    ("select_right_handle", bool, 1),
)

#: Components of each animatable pose-bone property.
POSE_PROPERTIES = {"location": 3, "rotation_quaternion": 4, "rotation_euler": 3,
                   "rotation_axis_angle": 4, "scale": 3}


def _enum_value(attr: str, identifier: str) -> int:
    return bpy.types.Keyframe.bl_rna.properties[attr].enum_items[identifier].value


def bone_data_path(bone_name: str, prop: str) -> str:
    """The f-curve data path of a pose-bone property (the name quoted the way Blender does)."""
    escaped = bone_name.replace("\\", "\\\\").replace('"', '\\"')
    return f'pose.bones["{escaped}"].{prop}'


# ---------------------------------------------------------------------------------------------
# Action, slot, channelbag


def find_channelbag(obj: bpy.types.Object):
    """The channelbag of ``obj``'s assigned action slot, or ``None`` when there is none."""
    ad = obj.animation_data
    if ad is None or ad.action is None or ad.action_slot is None:
        return None
    for layer in ad.action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(ad.action_slot)
            if bag is not None:
                return bag
    return None


def ensure_channelbag(obj: bpy.types.Object):
    """The channelbag of ``obj``'s action slot, creating action, slot, layer and strip as needed."""
    ad = obj.animation_data or obj.animation_data_create()
    if ad.action is None:
        ad.action = bpy.data.actions.new(f"{obj.name}Action")
    action = ad.action
    if ad.action_slot is None:
        suitable = list(ad.action_suitable_slots)
        slot = suitable[0] if suitable else action.slots.new(id_type=obj.id_type, name=obj.name)
        # Re-assigning the slot that is already assigned crashes Blender 4.5: compare handles.
        if ad.action_slot_handle != slot.handle:
            ad.action_slot = slot
    slot = ad.action_slot
    try:  # Blender 5.0+
        from bpy_extras.anim_utils import action_ensure_channelbag_for_slot
    except ImportError:  # Blender 4.4/4.5: the same steps by hand
        if not action.layers:
            action.layers.new("Layer")
        layer = action.layers[0]
        strip = layer.strips[0] if layer.strips else layer.strips.new(type="KEYFRAME")
        return strip.channelbag(slot, ensure=True)
    return action_ensure_channelbag_for_slot(action, slot)


def _ensure_fcurve(bag, data_path: str, index: int, group: str | None):
    fcurve = bag.fcurves.find(data_path, index=index)
    if fcurve is None:
        fcurve = bag.fcurves.new(data_path, index=index)
    if group and (fcurve.group is None or fcurve.group.name != group):
        grp = bag.groups.get(group) or bag.groups.new(group)
        fcurve.group = grp
    return fcurve


# ---------------------------------------------------------------------------------------------
# Key tables: every attribute of every key of one f-curve as numpy arrays


def read_keys(fcurve) -> dict[str, np.ndarray]:
    """All keyframe attributes of ``fcurve``: ``{attr: array (n, components)}``."""
    points = fcurve.keyframe_points
    n = len(points)
    table = {}
    for attr, dtype, width in _KEY_ATTRS:
        flat = np.empty(n * width, dtype=dtype)
        if n:
            points.foreach_get(attr, flat)
        table[attr] = flat.reshape(n, width)
    return table


def write_keys(fcurve, table: Mapping[str, np.ndarray]) -> None:
    """Replace all keys of ``fcurve`` by ``table`` (as returned by :func:`read_keys`)."""
    points = fcurve.keyframe_points
    n = len(table["co"])
    points.clear()
    if n:
        points.add(n)
        for attr, dtype, _width in _KEY_ATTRS:
            points.foreach_set(attr, np.ascontiguousarray(table[attr], dtype=dtype).ravel())
    fcurve.update()


#: The attributes :func:`write_new_keys` sets: ``keyframe_points.add`` gives new keys
#: automatic clamped handle types, automatic easing and the keyframe type (ignoring the user's
#: preferences), which :func:`_new_key_table` gives them too, and ``FCurve.update`` places
#: automatic handles.
_NEW_KEY_ATTRS = ("co", "interpolation", "amplitude", "back", "period", "select_control_point",
                  "select_left_handle", "select_right_handle")


def write_new_keys(fcurve, table: Mapping[str, np.ndarray]) -> None:
    """Give ``fcurve``, which has no keys, the keys of a :func:`_new_key_table`: only what
    differs from the keys ``keyframe_points.add`` makes is set (about half the attributes)."""
    points = fcurve.keyframe_points
    n = len(table["co"])
    if n:
        points.add(n)
        for attr, dtype, _width in _KEY_ATTRS:
            if attr in _NEW_KEY_ATTRS:
                points.foreach_set(attr, np.ascontiguousarray(table[attr], dtype=dtype).ravel())
    fcurve.update()


def _new_key_table(frames: np.ndarray, values: np.ndarray, interpolation: int) -> dict:
    n = len(frames)
    table = {attr: np.zeros((n, width), dtype=dtype) for attr, dtype, width in _KEY_ATTRS}
    table["co"][:, 0] = frames
    table["co"][:, 1] = values
    # Handles are placed by ``FCurve.update`` for automatic handle types.
    table["handle_left"][:] = table["co"]
    table["handle_right"][:] = table["co"]
    auto = _enum_value("handle_left_type", "AUTO_CLAMPED")
    table["handle_left_type"][:] = auto
    table["handle_right_type"][:] = auto
    table["interpolation"][:] = interpolation
    table["easing"][:] = _enum_value("easing", "AUTO")
    table["type"][:] = _enum_value("type", "KEYFRAME")
    table["back"][:] = 1.70158  # Blender's defaults for the dynamic easing types
    table["amplitude"][:] = 0.8
    table["period"][:] = 4.1
    return table


def _merge(old: dict, new: dict, start: float, end: float) -> dict:
    keep = (old["co"][:, 0] < start - FRAME_EPS) | (old["co"][:, 0] > end + FRAME_EPS)
    merged = {attr: np.concatenate([old[attr][keep], new[attr]]) for attr in new}
    order = np.argsort(merged["co"][:, 0], kind="stable")
    return {attr: arr[order] for attr, arr in merged.items()}


# ---------------------------------------------------------------------------------------------
# Writing


#: The names of the modifiers a cycle is written with (a later bake replaces them).
CYCLE_MODIFIER = "Coupled Spine cycle"
WARMUP_MODIFIER = "Coupled Spine warm-up"


@dataclass
class Channel:
    """Values of one animated property component over the baked frames.

    ``frames``: this channel's own key frames (default: the frames given to
    :func:`write_channels`).  ``warmup``: ``(frames, values)`` before the first key: the keys
    are then one cycle that Blender repeats to the end, the warm-up held by an Envelope
    modifier (``None``: plain keys).
    """

    data_path: str
    index: int
    values: np.ndarray
    group: str | None = None
    frames: np.ndarray | None = None
    warmup: tuple[np.ndarray, np.ndarray] | None = None


def own_modifiers(fcurve) -> list:
    """The modifiers a cycle bake added to ``fcurve``."""
    return [m for m in fcurve.modifiers if m.name in (CYCLE_MODIFIER, WARMUP_MODIFIER)]


def can_cycle(bag, data_path: str, index: int, start: float, end: float) -> bool:
    """Whether a channel can be written as a repeated cycle over ``start..end``: it has no key
    outside that range and no modifier of the user's (a Cycles modifier repeats every key of
    its curve and must come first).

    Args:
        bag: The channelbag, or None (no channels: any can cycle).
        data_path: The f-curve data path.
        index: The array index of the channel.
        start: First frame of the cycle.
        end: Last frame of the cycle.
    """
    fcurve = bag.fcurves.find(data_path, index=index) if bag is not None else None
    if fcurve is None:
        return True
    mine = own_modifiers(fcurve)
    if any(m not in mine for m in fcurve.modifiers):
        return False
    if not len(fcurve.keyframe_points):
        return True
    co = read_keys(fcurve)["co"][:, 0]
    return bool(np.all((co >= start - FRAME_EPS) & (co <= end + FRAME_EPS)))


def _add_cycle(fcurve, warmup: tuple[np.ndarray, np.ndarray] | None) -> None:
    cycles = fcurve.modifiers.new("CYCLES")
    cycles.name = CYCLE_MODIFIER
    cycles.mode_before, cycles.mode_after = "NONE", "REPEAT"
    frames, values = warmup if warmup is not None else ((), ())
    if not len(frames):
        return
    # At each warm-up frame min = max = the value: the curve is that value there, linear in
    # between (as linear keys are); at the cycle's first key the envelope is the identity.
    # Before the first key the Cycles modifier leaves the time as it is (mode_before NONE), so
    # the envelope sees the warm-up's own frames.
    envelope = fcurve.modifiers.new("ENVELOPE")
    envelope.name = WARMUP_MODIFIER
    envelope.reference_value, envelope.default_min, envelope.default_max = 0.0, -1.0, 1.0
    points = envelope.control_points
    for frame in frames:
        points.add(float(frame))
    points.add(float(fcurve.keyframe_points[0].co[0]))
    # Set through foreach_set: writing to a point ``add`` returned crashes Blender once the
    # points have been reallocated.
    low = np.append(np.asarray(values, dtype=np.float32), -1.0).astype(np.float32)
    high = low.copy()
    high[-1] = 1.0
    points.foreach_set("min", low)
    points.foreach_set("max", high)


def _check_frames(frames) -> np.ndarray:
    frames = np.asarray(frames, dtype=float)
    if frames.ndim != 1 or len(frames) == 0:
        raise ValueError("frames: expected a non-empty 1-D sequence")
    if np.any(np.diff(frames) <= 0):
        raise ValueError("frames must be strictly increasing")
    return frames


def write_channels(obj: bpy.types.Object, frames: Sequence[float], channels: Iterable[Channel],
                   interpolation: str = "LINEAR",
                   span: tuple[float, float] | None = None) -> int:
    """Key ``channels`` at ``frames`` into ``obj``'s action; return the number of keys written.

    Existing keys of those channels inside ``span`` (default ``[min(frames), max(frames)]``)
    are replaced, and the modifiers an earlier cycle bake added are removed; keys outside that
    range, and every other channel, are left as they were.

    Args:
        obj: The object whose action is written (created if missing).
        frames: The frames keyed, one per value of each channel.
        channels: The channels to key.
        interpolation: Blender's keyframe interpolation for the new keys.
        span: The frame range whose keys are replaced; None: that of ``frames``.
    """
    frames = _check_frames(frames)
    start, end = span if span is not None else (float(frames[0]), float(frames[-1]))
    interp = _enum_value("interpolation", interpolation)
    bag = ensure_channelbag(obj)
    written = 0
    for channel in channels:
        own = frames if channel.frames is None else _check_frames(channel.frames)
        values = np.asarray(channel.values, dtype=float)
        if values.shape != own.shape:
            raise ValueError(f"{channel.data_path}[{channel.index}]: {values.shape[0]} values "
                             f"for {len(own)} frames")
        fcurve = _ensure_fcurve(bag, channel.data_path, channel.index, channel.group)
        for modifier in own_modifiers(fcurve):
            fcurve.modifiers.remove(modifier)
        new = _new_key_table(own, values, interp)
        if len(fcurve.keyframe_points):
            write_keys(fcurve, _merge(read_keys(fcurve), new, start, end))
        else:
            write_new_keys(fcurve, new)
        if channel.warmup is not None:
            _add_cycle(fcurve, channel.warmup)
        written += len(own)
    return written


def continuous_quaternions(quats: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """``quats`` (frames first, ``w x y z`` last) with signs flipped so neighbours agree.

    Each quaternion is negated when its dot product with the (already fixed) previous one is
    negative; ``previous`` is the quaternion before the first one, if any.

    Args:
        quats: ``(frames, 4)``.
        previous: ``(4,)``, or None.

    Returns:
        A copy ``(frames, 4)``.
    """
    q = np.array(quats, dtype=float)
    if len(q) == 0:
        return q
    sign = np.ones(q.shape[:-1])
    sign[1:] = np.where(np.einsum("...i,...i->...", q[1:], q[:-1]) < 0.0, -1.0, 1.0)
    if previous is not None:
        sign[0] = np.where(np.einsum("...i,...i->...", q[0], previous) < 0.0, -1.0, 1.0)
    # A flip at frame k flips every later frame too: the running product of the signs.
    return q * np.cumprod(sign, axis=0)[..., None]


def value_before(bag, data_path: str, width: int, frame: float) -> np.ndarray | None:
    """The keyed value of a vector property at its last key before ``frame``, if any.

    Args:
        bag: The channelbag, or None.
        data_path: The property's data path.
        width: Its number of components.
        frame: The frame the key must lie before.

    Returns:
        ``(width,)``, or None if some component has no key before ``frame``.
    """
    if bag is None:
        return None
    out = np.empty(width)
    for i in range(width):
        fcurve = bag.fcurves.find(data_path, index=i)
        if fcurve is None or not len(fcurve.keyframe_points):
            return None
        co = read_keys(fcurve)["co"]
        before = co[co[:, 0] < frame - FRAME_EPS]
        if not len(before):
            return None
        out[i] = fcurve.evaluate(float(before[-1, 0]))
    return out


def write_pose_keys(obj: bpy.types.Object, frames: Sequence[float],
                    poses: Mapping[str, Mapping[str, np.ndarray]],
                    interpolation: str = "LINEAR") -> int:
    """Key pose-bone properties: ``poses[bone][prop]`` is an array ``(frames, components)``.

    ``prop`` is one of :data:`POSE_PROPERTIES`.  Quaternion signs are made continuous along the
    frames, and with the key just before the range when one exists.  Channels are grouped by
    bone name, as Blender's own keying does.  Returns the number of keys written.
    """
    frames = np.asarray(frames, dtype=float)
    bag = find_channelbag(obj)
    channels = []
    for bone, props in poses.items():
        if bone not in obj.pose.bones:
            raise KeyError(f"{obj.name} has no pose bone {bone!r}")
        for prop, values in props.items():
            width = POSE_PROPERTIES.get(prop)
            if width is None:
                raise ValueError(f"cannot key pose bone property {prop!r}")
            values = np.asarray(values, dtype=float)
            if values.shape != (len(frames), width):
                raise ValueError(f"{bone}.{prop}: expected shape {(len(frames), width)}, "
                                 f"got {values.shape}")
            path = bone_data_path(bone, prop)
            if prop == "rotation_quaternion":
                values = continuous_quaternions(
                    values, value_before(bag, path, width, float(frames[0])))
            channels.extend(Channel(path, i, values[:, i], bone) for i in range(width))
    return write_channels(obj, frames, channels, interpolation)


# ---------------------------------------------------------------------------------------------
# Snapshot and restore


_MODIFIER_SKIP = {"rna_type", "type", "active", "show_expanded", "is_valid"}


def _modifier_record(modifier) -> dict:
    """Every writable setting of an F-curve modifier (and an envelope's points)."""
    values = {p.identifier: getattr(modifier, p.identifier)
              for p in modifier.bl_rna.properties
              if p.identifier not in _MODIFIER_SKIP and not p.is_readonly
              and p.type in {"BOOLEAN", "INT", "FLOAT", "ENUM", "STRING"}}
    values = {k: tuple(v) if hasattr(v, "__len__") and not isinstance(v, str | set) else v
              for k, v in values.items()}
    points = ([(p.frame, p.min, p.max) for p in modifier.control_points]
              if modifier.type == "ENVELOPE" else [])
    return {"type": modifier.type, "values": values, "points": points}


def _restore_modifiers(fcurve, records: list[dict]) -> None:
    for modifier in list(fcurve.modifiers):
        fcurve.modifiers.remove(modifier)
    for record in records:
        modifier = fcurve.modifiers.new(record["type"])
        for key, value in record["values"].items():
            with contextlib.suppress(AttributeError, TypeError, ValueError):
                setattr(modifier, key, value)
        if record["points"]:
            frames, low, high = (np.array(c, dtype=np.float32) for c in zip(*record["points"],
                                                                            strict=True))
            for frame in frames:
                modifier.control_points.add(float(frame))
            modifier.control_points.foreach_set("min", low)
            modifier.control_points.foreach_set("max", high)


def copy_modifiers(source, target) -> None:
    """Give f-curve ``target`` the modifiers of ``source`` (its own removed)."""
    _restore_modifiers(target, [_modifier_record(m) for m in source.modifiers])


@dataclass
class _CurveRecord:
    data_path: str
    index: int
    group: str | None
    keys: dict[str, np.ndarray]
    modifiers: list[dict] = field(default_factory=list)


@dataclass
class KeySnapshot:
    """Every f-curve key of an object's assigned slot, to put back after a cancelled bake.

    Store names only (undo and file loads invalidate Python references to Blender data).
    """

    object_name: str
    had_animation_data: bool
    action_name: str | None
    slot_handle: int | None
    curves: list[_CurveRecord] = field(default_factory=list)
    groups: list[str] = field(default_factory=list)

    @classmethod
    def capture(cls, obj: bpy.types.Object) -> KeySnapshot:
        """Record ``obj``'s action, slot and channels (keys, modifiers) for :meth:`restore`."""
        ad = obj.animation_data
        action = ad.action if ad is not None else None
        snap = cls(
            object_name=obj.name,
            had_animation_data=ad is not None,
            action_name=action.name if action is not None else None,
            slot_handle=ad.action_slot.handle if action is not None and ad.action_slot else None,
        )
        bag = find_channelbag(obj)
        if bag is not None:
            snap.groups = [g.name for g in bag.groups]
            for fcurve in bag.fcurves:
                group = fcurve.group.name if fcurve.group is not None else None
                snap.curves.append(_CurveRecord(
                    fcurve.data_path, fcurve.array_index, group, read_keys(fcurve),
                    [_modifier_record(m) for m in fcurve.modifiers]))
        return snap

    def restore(self) -> None:
        """Put every channel back as captured; drop channels (and an action) created since."""
        obj = bpy.data.objects[self.object_name]
        ad = obj.animation_data
        if self.action_name is None:
            # There was no action: unassign whatever the bake created, delete it if unused.
            if ad is not None and ad.action is not None:
                action = ad.action
                ad.action = None
                if action.users == 0:
                    bpy.data.actions.remove(action)
            if not self.had_animation_data and obj.animation_data is not None \
                    and not obj.animation_data.drivers and not obj.animation_data.nla_tracks:
                obj.animation_data_clear()
            return
        action = bpy.data.actions[self.action_name]
        if ad.action != action:
            ad.action = action
        if self.slot_handle is not None and ad.action_slot_handle != self.slot_handle:
            ad.action_slot_handle = self.slot_handle
        bag = find_channelbag(obj)
        if bag is None:
            if not self.curves:
                return
            bag = ensure_channelbag(obj)
        wanted = {(c.data_path, c.index) for c in self.curves}
        for fcurve in list(bag.fcurves):
            if (fcurve.data_path, fcurve.array_index) not in wanted:
                bag.fcurves.remove(fcurve)
        for record in self.curves:
            fcurve = _ensure_fcurve(bag, record.data_path, record.index, record.group)
            write_keys(fcurve, record.keys)
            if record.modifiers or len(fcurve.modifiers):
                _restore_modifiers(fcurve, record.modifiers)
        used = {fcurve.group.name for fcurve in bag.fcurves if fcurve.group is not None}
        for group in list(bag.groups):
            if group.name not in self.groups and group.name not in used:
                bag.groups.remove(group)


# ---------------------------------------------------------------------------------------------
# Baking into a new action


def bake_action_name(obj: bpy.types.Object, label: str) -> str:
    """The name of the action a bake into a new action writes: the original's (or the
    object's) and ``label``."""
    ad = obj.animation_data
    base = ad.action.name if ad is not None and ad.action is not None else obj.name
    return f"{base} {label}"


def assign_copy(obj: bpy.types.Object, name: str) -> bpy.types.Action:
    """Assign to ``obj`` a copy of its action (or a new action) named ``name``, on the slot of
    the same identifier; the original is left as it is (with a fake user, so it is saved and
    can be assigned again)."""
    ad = obj.animation_data or obj.animation_data_create()
    if ad.action is None:
        new = bpy.data.actions.new(name)
        ad.action = new
        ensure_channelbag(obj)
        return new
    new = ad.action.copy()
    new.name = name
    new.use_fake_user = False
    assign_keeping(obj, new)
    return new


def assign_keeping(obj: bpy.types.Object, action: bpy.types.Action) -> None:
    """Assign ``action`` to ``obj`` on the slot of the same identifier as the current one, the
    action it replaces kept (a fake user, so it is saved and can be assigned again)."""
    ad = obj.animation_data or obj.animation_data_create()
    original, slot = ad.action, ad.action_slot
    identifier = slot.identifier if slot is not None else None
    if original is not None and not original.use_fake_user:
        original.use_fake_user = True
    ad.action = action
    match = next((s for s in action.slots if s.identifier == identifier), None)
    if match is not None and ad.action_slot_handle != match.handle:
        ad.action_slot = match


def assign_back(obj: bpy.types.Object, original: str | None, slot_handle: int | None,
                fake_user: bool) -> None:
    """Undo :func:`assign_copy`: the original action (by name) and slot back, the copy
    removed.

    Args:
        obj: The object.
        original: Name of the action it had, or None for none.
        slot_handle: Handle of the slot it had, or None.
        fake_user: Whether the original had a fake user before (restored as it was).
    """
    ad = obj.animation_data
    made = ad.action if ad is not None else None
    if ad is not None:
        ad.action = bpy.data.actions.get(original) if original is not None else None
        if slot_handle is not None and ad.action is not None \
                and ad.action_slot_handle != slot_handle:
            ad.action_slot_handle = slot_handle
    if original is not None and original in bpy.data.actions:
        bpy.data.actions[original].use_fake_user = fake_user
    if made is not None and made.name != original and made.users == 0:
        bpy.data.actions.remove(made)
