"""Coupled Spine: anatomic spine rigging with prioritized IK and coupled vertebrae.

Raunhardt & Boulic, "Exploiting Coupled Joints".  This module only registers and unregisters;
see ``props`` (stored data), ``rig`` (building armatures), ``scene`` (Blender <-> solver),
``solving`` (one solve), ``handlers`` (live solving), ``operators`` and ``panel`` (the UI),
``bake`` and ``cli`` (baking, headless commands), ``adopt`` and ``adopt_operators`` (the
coupled spine on the user's own armature).
"""

from __future__ import annotations

from . import adopt_operators, bake, cli, handlers, operators, panel, periodic, props

# Order matters: property groups first, the bake sub-panel after its parent panel.
_MODULES = (props, periodic, operators, adopt_operators, panel, bake, handlers, cli)


def register() -> None:
    done = []
    try:
        for module in _MODULES:
            module.register()
            done.append(module)
    except Exception:
        for module in reversed(done):
            module.unregister()
        raise


def unregister() -> None:
    for module in reversed(_MODULES):
        module.unregister()
