"""Rigify, Blender's bundled rigging add-on, enabled once for the whole test session.

The adoption tests build Rigify's human metarig and generate its rig.  Blender keeps an
add-on enabled across ``read_homefile``, and registering Rigify's classes a second time is an
error, so every test module enables it through :func:`enable_rigify`, which enables it the way
the Preferences do, only if it is not enabled already.  No test disables it: it stays enabled
until the process ends.
"""

from __future__ import annotations

MODULE = "rigify"


def _raise(error: Exception) -> None:
    raise error


def enable_rigify() -> None:
    """Enable Rigify (its operators, e.g. ``pose.rigify_generate``) unless it is enabled."""
    import addon_utils  # Blender's, on the path once bpy is imported

    if addon_utils.check(MODULE)[1]:
        return
    addon_utils.enable(MODULE, default_set=True, handle_error=_raise)
    assert addon_utils.check(MODULE) == (True, True), addon_utils.check(MODULE)
