"""Coupled Spine: anatomic spine rigging with prioritized IK and coupled vertebrae.

Raunhardt & Boulic, "Exploiting Coupled Joints".  This module only registers and unregisters;
see ``props`` (stored data), ``rig`` (building armatures), ``scene`` (Blender <-> solver),
``solving`` (one solve), ``handlers`` (live solving), ``operators`` and ``panel`` (the UI),
``bake`` and ``cli`` (baking, headless commands), ``adopt`` and ``adopt_operators`` (the
coupled spine on the user's own armature).

In the ``bpy`` module (``import bpy`` in a plain Python, ``bpy.app.module``), a script that
registers the add-on and exits would crash the interpreter's exit on Blender 4.5 (signal 11,
or a hang: the Python callbacks of registered classes, such as a ``PointerProperty`` poll,
outlive Blender's own shutdown there).  :func:`register` therefore also unregisters at
interpreter exit when running as the module, unless :func:`unregister` ran first.
"""

from __future__ import annotations

import atexit

import bpy

from . import adopt_operators, bake, cli, handlers, operators, panel, periodic, props

# Order matters: property groups first, the bake sub-panel after its parent panel.
_MODULES = (props, periodic, operators, adopt_operators, panel, bake, handlers, cli)

_registered = False


def _unregister_at_exit() -> None:
    if _registered:
        unregister()


def register() -> None:
    global _registered
    done = []
    try:
        for module in _MODULES:
            module.register()
            done.append(module)
    except Exception:
        for module in reversed(done):
            module.unregister()
        raise
    _registered = True
    if getattr(bpy.app, "module", False):
        atexit.unregister(_unregister_at_exit)  # at most once
        atexit.register(_unregister_at_exit)


def unregister() -> None:
    global _registered
    for module in reversed(_MODULES):
        module.unregister()
    _registered = False
    atexit.unregister(_unregister_at_exit)
