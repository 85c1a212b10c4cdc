"""The lists: how a row of each is drawn, one drawer for a list with its buttons, and one add,
remove and move operator for every list, each parametrised by the collection's path.

A list's path is a Python path from the armature object to the collection, e.g.
``coupled_spine.tasks``, ``data.coupled_spine.constraints`` or
``data.coupled_spine.constraints[0].coefficients``; its active index lives beside it
(:data:`ACTIVE`).
"""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty

from ..bridge import goals
from ..solving import rigwatch
from .properties import TASK_ICONS

#: Collection name -> the property beside it holding the active item's index.
ACTIVE = {
    "tasks": "active_task",
    "constraints": "active_constraint",
    "coefficients": "active_coefficient",
}

LIST_ADD = "coupled_spine.list_add"
LIST_REMOVE = "coupled_spine.list_remove"
LIST_MOVE = "coupled_spine.list_move"


class COUPLED_SPINE_UL_tasks(bpy.types.UIList):  # noqa: N801
    def draw_item(self, context, layout, data, item, icon, active_data, active_prop, index=0):
        row = layout.row(align=True)
        lost = item.target is None or not item.target.users_scene  # its goal is unlinked or deleted
        row.active = item.enabled and not lost
        row.prop(item, "enabled", text="")
        icon = "ERROR" if lost else TASK_ICONS.get(item.kind, "DOT")
        row.label(text=item.name or f"task {index + 1}", icon=icon)
        row.label(text="COM" if item.kind == "COM" else (item.bone or "?"))
        row.label(text=f"p{item.priority}  w{item.weight:g}")


class COUPLED_SPINE_UL_constraints(bpy.types.UIList):  # noqa: N801
    def draw_item(self, context, layout, data, item, icon, active_data, active_prop, index=0):
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        row.prop(item, "name", text="", emboss=False)
        row.label(text="=" if item.kind == "EQUALITY" else "<=")
        row.label(text=f"{item.rhs:g}")


class COUPLED_SPINE_UL_terms(bpy.types.UIList):  # noqa: N801
    def draw_item(self, context, layout, data, item, icon, active_data, active_prop, index=0):
        row = layout.row(align=True)
        row.prop(item, "value", text="")
        row.label(text=f"{item.bone or '?'} {item.axis}", icon="BONE_DATA")


def active_item(owner, items: str):
    """``owner.<items>``'s active item, or None when its index is out of range."""
    collection, index = getattr(owner, items), getattr(owner, ACTIVE[items])
    return collection[index] if 0 <= index < len(collection) else None


def add_item(owner, items: str):
    """Append a new item to ``owner.<items>``, make it the active one and return it."""
    collection = getattr(owner, items)
    item = collection.add()
    setattr(owner, ACTIVE[items], len(collection) - 1)
    return item


def remove_item(owner, items: str) -> bool:
    """Remove ``owner.<items>``'s active item and keep the active index in range; False (nothing
    removed) when no item is active."""
    collection, index = getattr(owner, items), getattr(owner, ACTIVE[items])
    if not 0 <= index < len(collection):
        return False
    collection.remove(index)
    setattr(owner, ACTIVE[items], max(0, min(index, len(collection) - 1)))
    lists_changed()
    return True


def lists_changed() -> None:
    """Removing or moving items sets no property: tell live solving to read the rig and the
    tasks again."""
    rigwatch.changed()
    rigwatch.settings_changed()


def resolve(obj, path: str):
    """``(owner, collection name)`` of ``path`` (see the module) on armature object ``obj``;
    ``None`` if it does not name one of the lists."""
    owner_path, _, items = path.rpartition(".")
    if items not in ACTIVE or not owner_path:
        return None
    try:
        owner = obj.path_resolve(owner_path)
    except ValueError:
        return None
    return (owner, items) if hasattr(owner, items) else None


def armature_poll(cls, context) -> bool:
    """An operator's poll: is there an armature to work on (:func:`..bridge.goals.armature_of`)?"""
    if goals.armature_of(context) is None:
        cls.poll_message_set("Select an armature (or one of its goals)")
        return False
    return True


def _new_constraint(obj, owner, item) -> None:
    item.name = f"coupling {len(owner.constraints)}"


def _new_term(obj, owner, item) -> None:
    active = obj.data.bones.active
    item.bone = active.name if active else ""


#: Collection name -> what a new item gets (after it is added).
_NEW = {"constraints": _new_constraint, "coefficients": _new_term}


class _ListOperator:
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    path: StringProperty(name="List", description="The list's path from the armature object",
                         options={"HIDDEN", "SKIP_SAVE"})

    @classmethod
    def poll(cls, context):
        return armature_poll(cls, context)

    def _list(self, context):
        obj = goals.armature_of(context)
        found = resolve(obj, self.path)
        if found is None:
            self.report({"ERROR"}, f"no list {self.path!r} on {obj.name!r}")
        return obj, found


class COUPLED_SPINE_OT_list_add(_ListOperator, bpy.types.Operator):  # noqa: N801
    """Add an item to the list and make it the active one"""

    bl_idname = LIST_ADD
    bl_label = "Add Item"

    def execute(self, context):
        obj, found = self._list(context)
        if found is None:
            return {"CANCELLED"}
        owner, items = found
        item = add_item(owner, items)
        new = _NEW.get(items)
        if new is not None:
            new(obj, owner, item)
        return {"FINISHED"}


class COUPLED_SPINE_OT_list_remove(_ListOperator, bpy.types.Operator):  # noqa: N801
    """Remove the list's active item"""

    bl_idname = LIST_REMOVE
    bl_label = "Remove Item"

    def execute(self, context):
        _obj, found = self._list(context)
        if found is None or not remove_item(*found):
            return {"CANCELLED"}
        return {"FINISHED"}


class COUPLED_SPINE_OT_list_move(_ListOperator, bpy.types.Operator):  # noqa: N801
    """Move the list's active item up or down"""

    bl_idname = LIST_MOVE
    bl_label = "Move Item"

    direction: EnumProperty(name="Direction", items=[("UP", "Up", ""), ("DOWN", "Down", "")],
                            options={"SKIP_SAVE"})

    def execute(self, context):
        _obj, found = self._list(context)
        if found is None:
            return {"CANCELLED"}
        owner, items = found
        collection, index = getattr(owner, items), getattr(owner, ACTIVE[items])
        to = index + (-1 if self.direction == "UP" else 1)
        if not (0 <= index < len(collection) and 0 <= to < len(collection)):
            return {"CANCELLED"}
        collection.move(index, to)
        setattr(owner, ACTIVE[items], to)
        lists_changed()
        return {"FINISHED"}


def _button(layout, idname: str, icon: str, path: str | None, **values) -> None:
    op = layout.operator(idname, icon=icon, text="")
    if path is not None:
        op.path = path
        for name, value in values.items():
            setattr(op, name, value)


def draw_list(layout, list_type: str, owner, items: str, path: str, *, rows: int = 4,
              add: str | None = None, remove: str | None = None):
    """``owner.<items>`` as a list with add, remove and move buttons beside it.

    Args:
        list_type: the ``UIList`` drawing its rows.
        path: the list's path from the armature object (see the module).
        add, remove: another operator for that button (the goals' add and remove also create
            and delete the goal object); by default the generic ones.

    Returns:
        The buttons' column, for more buttons.
    """
    row = layout.row()
    row.template_list(list_type, "", owner, items, owner, ACTIVE[items], rows=rows)
    col = row.column(align=True)
    _button(col, add or LIST_ADD, "ADD", None if add else path)
    _button(col, remove or LIST_REMOVE, "REMOVE", None if remove else path)
    _button(col, LIST_MOVE, "TRIA_UP", path, direction="UP")
    _button(col, LIST_MOVE, "TRIA_DOWN", path, direction="DOWN")
    return col


classes = (
    COUPLED_SPINE_UL_tasks,
    COUPLED_SPINE_UL_constraints,
    COUPLED_SPINE_UL_terms,
    COUPLED_SPINE_OT_list_add,
    COUPLED_SPINE_OT_list_remove,
    COUPLED_SPINE_OT_list_move,
)
