"""Coupled Spine: anatomic spine rigging with prioritized IK and coupled vertebrae.

Raunhardt & Boulic, "Exploiting Coupled Joints".  This module is the registry: it registers
every module's ``classes`` in one ordered pass (property groups first, then the pointer
properties that hold them, the lists, operators and panels, menu entries, the live handlers and
the ``blender --command`` entry) and unregisters them in reverse.

The floors below it, each importing only the ones further down: ``ui`` (properties, panels,
lists, operators), ``solving`` (one :class:`~.solving.armature.ArmatureSolving` per armature,
live handlers, bake, periodic paths, settling), ``bridge`` (the scene read into the solver's
plain description and the pose written back) and ``solver`` (no Blender at all).  ``headless``
(the command line) stands beside ``ui``, on ``solving`` and ``bridge``.

In the ``bpy`` module (``import bpy`` in a plain Python, ``bpy.app.module``), a script that
registers the add-on and exits would crash the interpreter's exit on Blender 4.5 (signal 11,
or a hang: the Python callbacks of registered classes, such as a ``PointerProperty`` poll,
outlive Blender's own shutdown there).  :func:`register` therefore also unregisters at
interpreter exit when running as the module, unless :func:`unregister` ran first.
"""

from __future__ import annotations

import atexit

import bpy
from bpy.props import PointerProperty

from .headless import cli
from .solving import handlers
from .ui import lists, panels, properties
from .ui.operators import adoption, bake, goals, humanoid, periodic

#: Every class, in registration order: the property groups (one a group points to before it),
#: then, once the pointer properties hold them, lists, operators and panels (a sub-panel after
#: its parent).
PROPERTY_GROUPS = properties.classes
CLASSES = (
    *lists.classes,
    *humanoid.classes,
    *goals.classes,
    *adoption.classes,
    *bake.classes,
    *periodic.classes,
    *panels.classes,
)
MENUS = (*humanoid.menus, *adoption.menus)

_registered = False
command_handle = None  #: what ``bpy.utils.register_cli_command`` gave back (None: not registered)


def _unregister_at_exit() -> None:
    if _registered:
        unregister()


def _same_function(fn, other) -> bool:
    """``other`` is ``fn``, or a copy of it left by an earlier load of its module."""
    return (getattr(other, "__name__", "") == fn.__name__
            and getattr(other, "__module__", "") == fn.__module__)


def add_handlers() -> None:
    """Add the live handlers, each once (also after an add-on reload)."""
    remove_handlers()
    for name, fn in handlers.HANDLERS:
        getattr(bpy.app.handlers, name).append(fn)


def remove_handlers() -> None:
    """Remove the live handlers (also copies left by an earlier load of the add-on)."""
    for name, fn in handlers.HANDLERS:
        chain = getattr(bpy.app.handlers, name)
        for existing in [h for h in chain if _same_function(fn, h)]:
            chain.remove(existing)


def register_command() -> None:
    """Register ``blender --command coupled_spine`` (Blender 4.2+)."""
    global command_handle
    if command_handle is None and hasattr(bpy.utils, "register_cli_command"):
        command_handle = bpy.utils.register_cli_command(cli.COMMAND_ID, cli.blender_command)


def unregister_command() -> None:
    global command_handle
    if command_handle is not None:
        bpy.utils.unregister_cli_command(command_handle)
        command_handle = None


def _unregister_classes() -> None:
    for menu, draw in reversed(MENUS):
        getattr(bpy.types, menu).remove(draw)
    for cls in reversed(CLASSES):
        if cls.is_registered:
            bpy.utils.unregister_class(cls)
    for owner, attr, _group in reversed(properties.pointers):
        if hasattr(owner, attr):
            delattr(owner, attr)
    for cls in reversed(PROPERTY_GROUPS):
        if cls.is_registered:
            bpy.utils.unregister_class(cls)


def register() -> None:
    """Register every class, pointer property, menu entry, handler and the command."""
    global _registered
    try:
        for cls in PROPERTY_GROUPS:
            bpy.utils.register_class(cls)
        for owner, attr, group in properties.pointers:
            setattr(owner, attr, PointerProperty(type=group))
        for cls in CLASSES:
            bpy.utils.register_class(cls)
        for menu, draw in MENUS:
            getattr(bpy.types, menu).append(draw)
    except Exception:
        _unregister_classes()
        raise
    add_handlers()
    register_command()
    _registered = True
    if getattr(bpy.app, "module", False):
        atexit.unregister(_unregister_at_exit)  # at most once
        atexit.register(_unregister_at_exit)


def unregister() -> None:
    """Undo :func:`register`, last registered first."""
    global _registered
    unregister_command()
    remove_handlers()
    handlers.stop()
    _unregister_classes()
    _registered = False
    atexit.unregister(_unregister_at_exit)
