"""A solve on demand (the Solve button, the command line's ``solve``) with a goal out of reach:
it ends at a local lexicographic optimum and stops there by its own rule.

The built humanoid's left hand has a goal 10 cm above it (priority 2, reachable), the right
hand one 1 m beyond its reach to the side and 0.5 m in front (priority 1).  The solve keeps
the left hand on its goal and brings the right hand as close as the body lets it: scipy's
SLSQP (the out-of-reach benchmark's check), started at the pose written, with the left hand
held where it is, the couplings, the limits and the bones no goal recruits as constraints,
finds next to nothing more to gain (measured, bpy 5.3 and 4.5: 0.018 % on COUPLED8 in 15
iterations, 0.090 % on UNCOUPLED8 in 11), where the live and baked frames' solver (no Newton
phase, the damping as set) settles 0.18-0.37 % short, in 8-9 iterations.
"""

from __future__ import annotations

import copy
import re

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from benchmarks.on_demand import one_hand_held, three_levels  # noqa: E402
from benchmarks.out_of_reach import lowered_by_slsqp  # noqa: E402
from coupled_spine_addon.bridge import pose  # noqa: E402
from coupled_spine_addon.headless import cli  # noqa: E402
from coupled_spine_addon.solving import armature  # noqa: E402
from coupled_spine_addon.solving.build import FRAMES  # noqa: E402

HELD, FAR = 2, 1  # the priorities of the reachable goal and of the one out of reach
MOST = 50  # iterations within which the solve stops by its own rule
SPINES = ["COUPLED8", "UNCOUPLED8"]


def _one_hand_out_of_reach(humanoid, spine: str):
    obj = humanoid(spine, "FULL")
    held, far = one_hand_held(obj, held=HELD, far=FAR)
    # The settings as they come: Solve Iterations (100) is not what stops it.
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    return obj, held, far


def _distance(obj, bone: str, target) -> float:
    """How far ``bone``'s tail is from ``target``, as Blender evaluates them."""
    bpy.context.view_layer.update()
    tail = obj.matrix_world @ obj.pose.bones[bone].tail
    return float((tail - target.matrix_world.translation).length)


def _iterations(status: str) -> int:
    found = re.match(r"settled \(out of reach\), (\d+) iterations", status)
    assert found, status
    return int(found.group(1))


def _lowered_by_slsqp(solver, rig, moved: np.ndarray, q: np.ndarray, level: int = FAR) -> float:
    """How much further SLSQP lowers ``level``'s error from ``q`` (relative to it), the
    levels above held where they are, the couplings and limits kept, and the bones no goal
    recruits fixed (the add-on never moves them)."""
    here, lowered, violation = lowered_by_slsqp(solver, rig, q, level, fixed=~moved)
    assert violation <= 1e-6, f"SLSQP ended infeasible by {violation:.2g}"
    assert here > 0.0
    return (here - lowered) / here


@pytest.mark.parametrize("spine", SPINES)
def test_the_solve_button_ends_out_of_reach_at_a_local_optimum(humanoid, spine):
    obj, held, far = _one_hand_out_of_reach(humanoid, spine)
    s = obj.coupled_spine
    assert bpy.ops.coupled_spine.solve() == {"FINISHED"}
    assert _iterations(s.status) <= MOST  # stopped by its own rule
    # Blender's own evaluation: the left hand held on its goal, the right one as near as it gets.
    assert _distance(obj, "l_radiocarpal", held) <= s.tolerance
    reached = _distance(obj, "r_radiocarpal", far)
    build = armature.solving_of(obj).build[1]
    (names, (on_demand, _)), = build.solvers.items()
    assert on_demand.lexicographic_newton and on_demand.adaptive_damping
    q = pose.read_pose(obj, build.rig)
    # The live and baked frames' solver (no Newton phase) from the same start, the rest pose.
    frames = copy.deepcopy(on_demand)
    for option, value in FRAMES.items():
        setattr(frames, option, value)
    pose.rest_pose(obj)
    q0 = pose.read_pose(obj, build.rig)
    off = frames.solve(q0, max_iterations=s.solve_iterations, tolerance=s.tolerance,
                       min_progress=s.min_progress)
    assert off.settled and off.errors[HELD] <= s.tolerance
    assert reached <= off.errors[FAR], (reached, off.errors[FAR])
    moved = build.moved[names]
    gap = _lowered_by_slsqp(on_demand, build.rig, moved, q)
    gap_off = _lowered_by_slsqp(on_demand, build.rig, moved, off.q)
    assert gap <= 2e-3, f"SLSQP lowers the right hand's error by {100 * gap:.3f} % more"
    assert gap < gap_off, (gap, gap_off)


@pytest.mark.parametrize("spine", ["UNCOUPLED8", "COUPLED24"])
def test_below_a_level_out_of_reach_the_next_one_ends_at_its_own_optimum(humanoid, spine):
    """Three levels: the left hand held 10 cm above it (3), the right hand 1 m beyond reach
    (2), the head 1 m forward and 0.6 m down (1), both lower ones out of reach.  The head
    ends where SLSQP, holding both hands where they are, finds next to nothing more to gain
    (measured: 0.0008-0.009 %; 0.34-0.36 % while the posture pull moved along the levels'
    curvature).  On COUPLED8 the head still crawls below the held hand when the held phase's
    iterations run out, 0.28-0.30 % short (docs/method.md), so it is not among these."""
    obj = humanoid(spine, "FULL")
    out_of_reach = three_levels(obj)  # their priorities, highest first
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    s = obj.coupled_spine
    assert bpy.ops.coupled_spine.solve() == {"FINISHED"}
    assert _iterations(s.status) <= MOST
    build = armature.solving_of(obj).build[1]
    (names, (on_demand, _)), = build.solvers.items()
    q = pose.read_pose(obj, build.rig)
    assert on_demand.evaluate(q)[3] <= s.tolerance  # the held hand stays on its goal
    moved = build.moved[names]
    for level in out_of_reach:
        gap = _lowered_by_slsqp(on_demand, build.rig, moved, q, level)
        assert gap <= 2e-3, f"SLSQP lowers level {level} by {100 * gap:.3f} % more"


@pytest.mark.parametrize("spine", SPINES)
def test_at_the_default_settings_the_solve_button_settles_out_of_reach(humanoid, spine):
    """The solve on demand takes more iterations than a frame's Iterations: its own cap,
    Solve Iterations, lets it reach the optimum out of reach without touching a setting."""
    obj, _held, _far = _one_hand_out_of_reach(humanoid, spine)
    s = obj.coupled_spine
    defaults = s.bl_rna.properties
    assert (s.iterations, s.solve_iterations, s.min_progress) == (
        defaults["iterations"].default, defaults["solve_iterations"].default,
        pytest.approx(defaults["min_progress"].default))
    assert bpy.ops.coupled_spine.solve() == {"FINISHED"}
    assert s.status.startswith("settled (out of reach)"), s.status
    assert _iterations(s.status) > s.iterations, s.status  # a frame's cap would stop it short


def test_the_command_line_solve_settles_where_the_button_does(humanoid, tmp_path, capsys):
    obj, _held, _far = _one_hand_out_of_reach(humanoid, "COUPLED8")
    name = obj.name
    path = tmp_path / "reach.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    assert bpy.ops.coupled_spine.solve() == {"FINISHED"}
    rig = armature.solving_of(obj).build[1].rig
    button = pose.read_pose(obj, rig)
    out = tmp_path / "solved.blend"
    assert cli.main(["solve", str(path), "--output", str(out)]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    found = re.search(r"settled \(out of reach\) after (\d+) iterations", line)
    assert found, line
    assert int(found.group(1)) <= MOST
    bpy.ops.wm.open_mainfile(filepath=str(out))
    solved = pose.read_pose(bpy.data.objects[name], rig)
    # The same start and goals in another file: the same answer (to Blender's float32 pose).
    np.testing.assert_allclose(solved, button, atol=1e-5)
