"""Straight hinges on their limits, and the damping that adapts within a solve."""

from __future__ import annotations

import numpy as np

from solver import PositionTask, Solver
from solver.body.models import build_model
from solver.levels import AdaptiveDamping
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
    pulled = pulled_dofs(sk, [hand], [None], {0: 1.0}, 1e-6)
    bent, names = release(q, hinges, sk, pulled)
    assert names == ("r_elbow",)
    assert bent[sk.dof_names.index("r_elbow")] == BEND and np.count_nonzero(bent - q) == 1
    assert release(q, hinges, sk, pulled_dofs(sk, [hand], [None], {0: 0.0}, 1e-6)) is None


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
