"""Which path the add-on's solvers run on: the compiled kernel by default where it loads,
numpy where the armature's Solver Path setting or ``COUPLED_SPINE_KERNEL=numpy`` forces it;
the sidebar and the command line say which, and both paths pose the rig alike."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from mathutils import Vector  # noqa: E402
from test_bake import PERIOD, baking, make_chain  # noqa: E402, F401  (baking: a fixture)
from test_panel import _draw_all  # noqa: E402

from coupled_spine_addon.solver import kernel  # noqa: E402
from coupled_spine_addon.solver.kernel import loader  # noqa: E402
from coupled_spine_addon.solving import armature, build  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
COMPILED = f"compiled kernel ({loader.platform_tag()})"


@pytest.fixture
def compiled():
    """The compiled kernel, as the add-on loads it; skipped with the reason where it does not
    load (failed under ``COUPLED_SPINE_REQUIRE_KERNEL=1``)."""
    previous = kernel.reset(loader.load(environ={}))
    try:
        if not kernel.available():
            if os.environ.get("COUPLED_SPINE_REQUIRE_KERNEL") == "1":
                pytest.fail(f"the compiled kernel is required: {kernel.status()}")
            pytest.skip(kernel.status())
        yield
    finally:
        kernel.reset(previous)


def _labels(context) -> list[str]:
    return [text for what, text in _draw_all(context) if what == "label"]


def _solvers(obj) -> list:
    return [s for s, _ in armature.solving_of(obj).build[1].solvers.values() if s is not None]


def _solved_pose_at_rest(obj) -> np.ndarray:
    """The pose bones' matrices at rest."""
    assert bpy.ops.coupled_spine.rest_pose() == {"FINISHED"}
    bpy.context.view_layer.update()
    return np.array([[list(row) for row in pb.matrix] for pb in obj.pose.bones])


def _solved_pose(obj) -> np.ndarray:
    """Solve from the rest pose; the pose bones' matrices after it."""
    _solved_pose_at_rest(obj)
    assert bpy.ops.coupled_spine.solve() == {"FINISHED"}
    bpy.context.view_layer.update()
    return np.array([[list(row) for row in pb.matrix] for pb in obj.pose.bones])


def test_the_sidebar_says_which_path_runs_and_the_setting_forces_numpy(compiled, humanoid,
                                                                        goal):
    obj = humanoid("COUPLED8", "FULL")
    task = goal(obj, "l_radiocarpal", priority=2)
    # (Within reach with the spine's coupling inequalities kept: the neck, which no hand goal
    # recruits, is held, and the thorax stops where the inequality tying it to the neck is.)
    task.target.location += Vector((0.05, 0.1, 0.05))
    obj.coupled_spine.solve_iterations = 60
    assert obj.coupled_spine.kernel == "AUTO"
    on_kernel = _solved_pose(obj)
    assert COMPILED in _labels(bpy.context)
    assert [s.kernel_status for s in _solvers(obj)] == [COMPILED]
    obj.coupled_spine.kernel = "NUMPY"
    on_numpy = _solved_pose(obj)
    assert build.FORCED in _labels(bpy.context) and COMPILED not in _labels(bpy.context)
    assert [s.kernel for s in _solvers(obj)] == ["numpy"]
    assert all(s.kernel_status.startswith("numpy: forced") for s in _solvers(obj))
    assert obj.coupled_spine.status.startswith("converged")
    # The same pose from the same start: the two paths agree to round-off (the solve's
    # tolerance is 1e-4 of the character's size).
    assert np.max(np.abs(on_kernel - on_numpy)) <= 1e-6
    assert np.max(np.abs(on_kernel - _solved_pose_at_rest(obj))) >= 1e-2  # (it did move)


def test_without_a_kernel_the_sidebar_says_why(humanoid, goal, tmp_path):
    missing = loader.load(tmp_path / "nothing.so", environ={})
    previous = kernel.reset(missing)
    try:
        obj = humanoid("COUPLED8", "FULL")
        goal(obj, "l_radiocarpal", priority=2)
        assert bpy.ops.coupled_spine.solve() == {"FINISHED"}
        assert missing.description in _labels(bpy.context)
        assert missing.description.startswith("numpy: no compiled kernel")
        assert [s.kernel_status for s in _solvers(obj)] == [missing.description]
    finally:
        kernel.reset(previous)


def _chain_scene(path: Path, setting: str = "AUTO") -> Path:
    bpy.ops.wm.read_homefile(use_empty=True)
    obj, _goal = make_chain()
    obj.coupled_spine.kernel = setting
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, PERIOD
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def _run_module(*args, **environment):
    env = {key: value for key, value in os.environ.items() if key != loader.ENVIRONMENT}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env.update(environment)
    return subprocess.run([sys.executable, "-m", "coupled_spine_addon", *map(str, args)],
                          capture_output=True, text=True, timeout=300, env=env, cwd=ROOT,
                          check=False)


def _said(proc) -> list[str]:
    assert proc.returncode == 0, proc.stderr
    return [ln for ln in proc.stderr.splitlines() if ln.startswith("coupled_spine: Chain: ")]


@pytest.mark.usefixtures("baking")
def test_the_command_line_says_which_path_runs(compiled, tmp_path):
    scene = _chain_scene(tmp_path / "scene.blend")
    forced = _chain_scene(tmp_path / "forced.blend", "NUMPY")
    args = ("--start", 1, "--end", 4, "--output-dir", tmp_path / "out", "--quiet")
    assert _said(_run_module("bake", scene, *args[:-1])) == [
        f"coupled_spine: Chain: solver on {COMPILED}"]
    assert _said(_run_module("bake", scene, *args[:-1], COUPLED_SPINE_KERNEL="numpy")) == [
        "coupled_spine: Chain: solver on numpy: forced by COUPLED_SPINE_KERNEL=numpy"]
    assert _said(_run_module("bake", forced, *args[:-1])) == [
        f"coupled_spine: Chain: solver on {build.FORCED}"]
    assert _said(_run_module("bake", scene, *args)) == []  # (--quiet: no progress lines)
    lines = {}
    for name, env in (("kernel", {}), ("numpy", {"COUPLED_SPINE_KERNEL": "numpy"})):
        proc = _run_module("solve", scene, "--frame", 3, **env)
        assert proc.returncode == 0, proc.stderr
        lines[name] = proc.stdout.strip().splitlines()[-1]
    assert f"ms, {COMPILED}), error P1=" in lines["kernel"]
    assert "ms, numpy: forced by COUPLED_SPINE_KERNEL=numpy), error P1=" in lines["numpy"]
    for line in lines.values():
        assert "Chain: converged after" in line
