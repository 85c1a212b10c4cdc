"""Straight hinges on their limits, and the damping that adapts within a solve."""

from __future__ import annotations

import numpy as np
import pytest

from solver import PositionTask, Solver
from solver.body.models import build_model
from solver.levels import (
    FAR_GAIN,
    MODEL_EXACT,
    MODEL_HELD,
    AdaptiveDamping,
    Level,
    far_levels,
    gain_ratios,
)
from solver.limbs import BEND, pulled_dofs, release, straight_hinges


def test_the_humanoids_straight_hinges_are_its_knees_and_elbows():
    sk = build_model("coupled8", "full").skeleton
    hinges = straight_hinges(sk, np.zeros(sk.n_dofs, dtype=bool))
    assert sorted(sk.dof_names[k] for k in hinges) == ["l_elbow", "l_knee", "r_elbow", "r_knee"]
    coupled = np.zeros(sk.n_dofs, dtype=bool)
    coupled[sk.dof_names.index("l_knee")] = True  # a hinge a coupling row touches is left
    assert "l_knee" not in {sk.dof_names[k] for k in straight_hinges(sk, coupled)}


def test_only_a_hinge_an_unmet_effector_goal_pulls_is_bent():
    model = build_model("uncoupled8", "full")
    sk = model.skeleton
    joint, point = model.sites["r_hand"]
    hand = PositionTask(name="hand", effector=joint, point=point, goal=np.zeros(3))
    q = sk.zero()
    hinges = straight_hinges(sk, np.zeros(sk.n_dofs, dtype=bool))
    kin = sk.forward(q)
    pulled = pulled_dofs(kin, [hand], [None], {0: 1.0}, 1e-6)
    bent, names = release(q, hinges, sk, pulled)
    assert names == ("r_elbow",)
    assert bent[sk.dof_names.index("r_elbow")] == BEND and np.count_nonzero(bent - q) == 1
    assert release(q, hinges, sk, pulled_dofs(kin, [hand], [None], {0: 0.0}, 1e-6)) is None
    # A goal a little away bends the limb a little: its error over the lever arm.
    elbow = sk.dof_names.index("r_elbow")
    near = kin.point(sk.index[joint], np.asarray(point, float)) + [0.0, 0.0, 0.02]
    hand.set_goal(near)
    pulled = pulled_dofs(kin, [hand], [None], {0: 0.02}, 1e-6)
    arm = np.linalg.norm(near - [0.0, 0.0, 0.02] - kin.positions[sk.dof_joint[elbow]])
    assert release(q, hinges, sk, pulled)[0][elbow] == pytest.approx(0.02 / arm)


def test_bending_straight_limbs_can_be_turned_off():
    model = build_model("coupled8", "full")
    sk = model.skeleton
    joint, point = model.sites["r_heel"]
    kin = sk.forward(sk.zero())
    goal = kin.point(sk.index[joint], np.asarray(point, float)) + [0.0, 0.0, 0.2]
    task = PositionTask(name="heel", effector=joint, point=point, goal=goal)
    on = Solver(sk, [task]).solve(sk.zero(), max_iterations=3)
    off = Solver(sk, [task], bend_straight_limbs=False).solve(sk.zero(), max_iterations=3)
    assert on.iterations[0].released == ("r_knee",)
    assert not any(r.released for r in off.iterations)


def test_the_damping_shrinks_while_steps_are_kept_and_grows_back_where_they_fail():
    damping = AdaptiveDamping()
    values = [0.1, 0.2, 0.3]
    assert damping.apply(values) == values
    damping.adapt(2, False)  # the first two levels' own steps kept whole
    assert damping.apply(values) == [0.05, 0.1, 0.3]
    for _ in range(40):
        damping.adapt(3, False)
    assert damping.apply(values) == [v * AdaptiveDamping.FLOOR for v in values]
    damping.adapt(0, True)  # a whole step shortened: every level grows back
    assert damping.apply(values) == [v * AdaptiveDamping.FLOOR * AdaptiveDamping.GROW
                                     for v in values]
    damping.reset()
    assert damping.apply(values) == values
    fixed = AdaptiveDamping(adaptive=False)
    fixed.adapt(3, False)
    assert fixed.apply(values) == values


def test_a_solve_that_goes_on_from_the_last_one_bends_no_limb():
    """The next frame of live solving starts where the last solve iterated to: a straight
    hinge there is not bent (that would jump between frames); a solve that goes on from one
    that did not move (its goals were met) may bend it."""
    model = build_model("coupled8", "full")
    sk = model.skeleton
    kin = sk.forward(sk.zero())

    def site(name):
        joint, point = model.sites[name]
        return joint, point, kin.point(sk.index[joint], np.asarray(point, float))

    r_joint, r_point, r_hand = site("r_hand")
    l_joint, l_point, l_hand = site("l_hand")
    right = PositionTask(name="right", effector=r_joint, point=r_point, goal=r_hand,
                         priority=1)
    left = PositionTask(name="left", effector=l_joint, point=l_point, goal=l_hand,
                        recruited=["l_shoulder", "l_sternoclavicular", "l_radiocarpal"])
    solver = Solver(sk, [right, left], check_rules=False)
    met = solver.solve(sk.zero())  # met at rest: no iteration
    assert met.converged and not met.iterations
    right.set_goal(r_hand + [0.0, -0.1, 0.1])
    first = Solver(sk, [right, left], check_rules=False)
    assert first.solve(sk.zero(), max_iterations=2).iterations[0].released == ("r_elbow",)
    assert solver.solve(met.q, max_iterations=2).iterations[0].released == ("r_elbow",)
    # A solve that moves the left arm only, then the right goal moves: it goes on from there.
    right.set_goal(r_hand)
    left.set_goal(l_hand + [0.0, -0.1, 0.05])
    moved = solver.solve(sk.zero(), max_iterations=5)
    # (Straight: on its limit within 1e-12, as solver.limbs counts a hinge resting on it; its
    # limit row holds it at 0 on numpy, at 1e-18 on the kernel, whose sums run in another
    # order; a bend would be 0.4 rad.)
    assert moved.iterations and abs(moved.q[sk.dof_names.index("r_elbow")]) <= 1e-12
    right.set_goal(r_hand + [0.0, -0.1, 0.1])
    after = solver.solve(moved.q, max_iterations=3)
    assert not any(r.released for r in after.iterations)


def test_a_level_shrinks_its_damping_only_where_its_linear_model_held():
    damping = AdaptiveDamping()
    damping.adapt(3, False, [True, None, False])
    assert damping.factors == [0.5, 1.0, 1.0]
    damping.adapt(3, False, [True, True, True])
    damping.adapt(3, False, [False, None, True])  # failed: back up; met: kept
    assert damping.factors == [1.0, 0.5, 0.25]
    J = np.eye(2)
    levels = [Level(1, J, np.ones(2)), Level(0, J, np.ones(2))]
    step = np.array([0.5, 0.5])  # predicts the error halved
    ratios = gain_ratios(levels, [np.ones(2), np.ones(2)], {1: 1.0, 0: 1.0},
                         [np.full(2, 0.5), np.full(2, 0.99)], step, 1e-6)
    assert ratios == pytest.approx([1.0, (2 - 2 * 0.99**2) / 1.5])
    # the second gained 3 % of what its model promised: its model did not hold
    assert [r >= MODEL_HELD for r in ratios] == [True, False]
    assert gain_ratios(levels, [np.ones(2), np.ones(2)], {1: 0.0, 0: 1.0},
                       [np.full(2, 0.5), np.full(2, 0.5)], step, 1e-6)[0] is None


def test_a_level_far_from_its_goal_shrinks_its_damping_only_where_its_model_was_near_exact():
    """A level far from its goal shrinks on a gain of at least ``MODEL_EXACT`` of its
    model's, keeps its damping on less (a level near its goal shrinks on it), and grows it
    back where the model failed."""
    damping = AdaptiveDamping()
    short = 0.5 * (MODEL_EXACT + 0.25)  # held, but short of exact
    damping.adapt(3, False, [short, short, 0.95], [True, False, True])
    assert damping.factors == [1.0, 0.5, 0.5]
    damping.adapt(3, False, [0.1, short, short], [True, True, False])
    assert damping.factors == [1.0, 0.5, 0.25]


def test_the_gain_ratios_and_the_levels_far_from_their_goals_against_their_gains_written_out():
    J = np.array([[1.0, 0.0], [0.0, 2.0]])
    r, step = np.array([0.3, -0.4]), np.array([0.1, -0.05])
    r_new = np.array([0.21, -0.33])
    predicted = r - J @ step
    gain = r @ r - predicted @ predicted  # 0.11 of |r|^2 = 0.25
    expected = (r @ r - r_new @ r_new) / gain
    ratios = gain_ratios([Level(1, J, 0.5 * r), Level(0, J, r)], [r, r], {1: 0.5, 0: 1e-9},
                         [r_new, r_new], step, 1e-6)
    assert ratios[0] == pytest.approx(expected, rel=1e-12) and ratios[1] is None
    # Clamped and heading there; clamped 20 times farther, its gain under FAR_GAIN of its
    # error; not clamped.
    far_r = 20.0 * r
    far_gain = far_r @ far_r - (far_r - J @ step) @ (far_r - J @ step)
    assert gain / (r @ r) >= FAR_GAIN > far_gain / (far_r @ far_r)
    levels = [Level(2, J, 0.5 * r), Level(1, J, 0.5 * r), Level(0, J, r)]
    assert far_levels(levels, [r, far_r, r], step) == [True, False, False]
