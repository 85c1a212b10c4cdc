"""Fixtures for the add-on tests: real Blender (the ``bpy`` module), a fresh empty file per test.

Every test module starts with ``pytest.importorskip("bpy")``, so without Blender the modules
are skipped, unless ``COUPLED_SPINE_REQUIRE_BPY=1`` (CI): then a missing ``bpy`` is an error.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # tests import the add-on package from the repository root
    sys.path.insert(0, str(ROOT))

if os.environ.get("COUPLED_SPINE_REQUIRE_BPY") == "1" and importlib.util.find_spec("bpy") is None:
    raise ImportError(
        "COUPLED_SPINE_REQUIRE_BPY=1 but bpy cannot be imported: install the bpy wheel "
        "(requirements/blender-*.txt) into this interpreter"
    )


@pytest.fixture
def addon():
    """An empty file with the add-on registered; unregistered again afterwards."""
    import bpy

    import coupled_spine_addon

    bpy.ops.wm.read_homefile(use_empty=True)
    coupled_spine_addon.register()
    try:
        yield coupled_spine_addon
    finally:
        coupled_spine_addon.unregister()
        bpy.ops.wm.read_homefile(use_empty=True)


@pytest.fixture
def humanoid(addon):
    """``make(spine, body)``: add a humanoid with the operator and return the armature object
    (live solving off unless ``live=True``: tests solve when they mean to)."""
    import bpy

    def make(spine="UNCOUPLED8", body="FULL", live=False, **options):
        result = bpy.ops.coupled_spine.add_humanoid(spine=spine, body=body, live=live,
                                                    **options)
        assert result == {"FINISHED"}
        obj = bpy.context.active_object
        assert obj.type == "ARMATURE"
        return obj

    return make


@pytest.fixture
def goal():
    """``add(obj, bone, kind="POSITION", **task)``: add a goal with the operator; the task."""
    import bpy

    def add(obj, bone="", kind="POSITION", **options):
        bpy.context.view_layer.objects.active = obj
        before = len(obj.coupled_spine.tasks)
        assert bpy.ops.coupled_spine.add_goal(kind=kind, bone=bone, **options) == {"FINISHED"}
        assert len(obj.coupled_spine.tasks) == before + 1
        return obj.coupled_spine.tasks[-1]

    return add


_EXIT_STATUS = []


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS.append(int(exitstatus))


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """The bpy 4.5 module hangs at exit once Rigify has been registered (the adoption tests
    enable it: rigify_addon.py; Rigify's own unregister does not prevent it): end the process
    here, with pytest's status, after everything is reported."""
    bpy = sys.modules.get("bpy")
    if bpy is None or "rigify" not in sys.modules or bpy.app.version >= (5, 0, 0):
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_EXIT_STATUS[-1] if _EXIT_STATUS else 0)
