"""The recruiting rules (3), (4) and (5) of Raunhardt & Boulic on small coupled chains."""

from __future__ import annotations

import numpy as np
import pytest

from solver import (
    ComTask,
    Joint,
    JointType,
    LinearEquality,
    PositionTask,
    PostureTask,
    RecruitingError,
    Skeleton,
    Solver,
)
from solver.constraints import compile_rows
from solver.recruiting import (
    ancestor_joints,
    check_recruiting,
    coupling_groups,
    recruited_joints,
)


def tree() -> Skeleton:
    """a - b - c - d - tip, and a branch x - xtip hanging from a."""
    z = (0.0, 0.0, 1.0)
    return Skeleton(
        [
            Joint("a", None, JointType.REVOLUTE, axis=z, mass=1.0),
            Joint("b", "a", JointType.REVOLUTE, offset=(1, 0, 0), axis=z, mass=1.0),
            Joint("c", "b", JointType.REVOLUTE, offset=(1, 0, 0), axis=(0, 1, 0), mass=1.0),
            Joint("d", "c", JointType.SWING, offset=(1, 0, 0), axis=(1, 0, 0), mass=1.0),
            Joint("tip", "d", JointType.FIXED, offset=(1, 0, 0), mass=1.0),
            Joint("x", "a", JointType.REVOLUTE, offset=(0, 1, 0), axis=z, mass=1.0),
            Joint("xtip", "x", JointType.FIXED, offset=(0, 1, 0), mass=1.0),
        ]
    )


def hi(recruited, priority=1):
    return PositionTask(
        name="hi", effector="tip", goal=[3.0, 1.0, 0.5], priority=priority, recruited=recruited
    )


def lo(effector, recruited, priority=0):
    return PositionTask(
        name="lo", effector=effector, goal=[1.0, 1.0, 0.0], priority=priority, recruited=recruited
    )


XA = LinearEquality("xa", {"x": 1.0, "a": -0.5})


def rows(sk, eqs):
    return compile_rows(sk, eqs)[0]


# -- the sets ---------------------------------------------------------------------------------


def test_rec_and_anc():
    sk = tree()
    names = [j.name for j in sk.joints]
    t = hi(None)
    assert [names[i] for i in np.flatnonzero(recruited_joints(sk, t))] == [
        "a",
        "b",
        "c",
        "d",
        "tip",
    ]
    assert np.array_equal(ancestor_joints(sk, t), recruited_joints(sk, t))
    t = hi(["c", "d"])
    assert [names[i] for i in np.flatnonzero(recruited_joints(sk, t))] == ["c", "d"]
    com = ComTask(name="com")
    assert recruited_joints(sk, com).all() and ancestor_joints(sk, com).all()


def test_coupling_groups_are_transitive():
    sk = tree()
    groups = coupling_groups(
        sk,
        rows(
            sk,
            [
                LinearEquality("1", {"a": 1.0, "x": 1.0}),
                LinearEquality("2", {"x": 1.0, "d.sz": 1.0}),
                LinearEquality("3", {"b": 1.0}),
            ],
        ),
    )
    i = sk.index
    assert groups[i["a"]] == groups[i["x"]] == groups[i["d"]]
    assert len({groups[i["b"]], groups[i["c"]], groups[i["a"]]}) == 3


def test_unknown_recruited_joint():
    sk = tree()
    with pytest.raises(RecruitingError, match=r"'hi'.*'knee'"):
        check_recruiting(sk, [hi(["c", "knee"])], rows(sk, []))


# -- rule (3) ---------------------------------------------------------------------------------


def test_rule_3_lower_task_moves_an_unrecruited_joint_of_a_higher_one():
    sk = tree()
    tasks = [hi(["c", "d"]), lo("b", ["a", "b"])]
    with pytest.raises(RecruitingError, match=r"rule \(3\)") as info:
        Solver(sk, tasks)
    message = str(info.value)
    assert "'lo'" in message and "'hi'" in message and "a, b" in message


def test_rule_3_made_valid():
    sk = tree()
    Solver(sk, [hi(["a", "b", "c", "d"]), lo("b", ["a", "b"])])  # hi recruits them too
    Solver(sk, [hi(["c", "d"]), lo("xtip", ["x"])])  # lo stays off hi's chain
    Solver(sk, [hi(["c", "d"], priority=0), lo("b", ["a", "b"], priority=1)])  # lo now on top


def test_rule_3_same_priority_is_not_checked():
    Solver(tree(), [hi(["c", "d"], priority=0), lo("b", ["a", "b"], priority=0)])


# -- rule (4) ---------------------------------------------------------------------------------


def test_rule_4_coupling_recruits_implicitly():
    """lo recruits only x, but x is coupled to a, which hi depends on and does not recruit."""
    sk = tree()
    tasks = [hi(["b", "c", "d"]), lo("xtip", ["x"])]
    Solver(sk, tasks)  # without the coupling: fine
    with pytest.raises(RecruitingError, match=r"rule \(4\)") as info:
        Solver(sk, tasks, [XA])
    message = str(info.value)
    assert "'lo'" in message and "'hi'" in message and "a" in message


def test_rule_4_made_valid_by_recruiting_the_coupled_region():
    sk = tree()
    Solver(sk, [hi(["a", "b", "c", "d", "x"]), lo("xtip", ["x"])], [XA])


def test_rule_4_a_higher_task_must_recruit_what_it_is_coupled_to():
    sk = tree()
    tasks = [hi(["a", "b", "c", "d"]), lo("xtip", ["x"])]
    with pytest.raises(RecruitingError, match=r"rule \(4\).*'hi'.*x"):
        Solver(sk, tasks, [XA])
    # The lowest task may be coupled beyond what it recruits (rule (5) then needs x recruited).
    Solver(sk, [hi(["a", "b", "c", "d"], priority=0), lo("xtip", ["x"], priority=0)], [XA])


# -- rule (5) ---------------------------------------------------------------------------------


def test_rule_5_orphans():
    sk = tree()
    tasks = [hi(None)]  # recruits a..tip; x is coupled to a, recruited by nobody
    with pytest.raises(RecruitingError, match=r"rule \(5\).*\bx\b"):
        Solver(sk, tasks, [XA])


def test_rule_5_posture_recruits_every_joint():
    sk = tree()
    posture = PostureTask(reference=sk.zero())
    solver = Solver(sk, [hi(None)], [XA], posture=posture)
    q = np.full(sk.n_dofs, 0.1)
    for _ in range(3):
        q, _ = solver.step(q)
    assert q[sk.dof_index["x"]] == pytest.approx(0.5 * q[sk.dof_index["a"]], abs=1e-12)


def test_rule_5_satisfied_by_another_task():
    sk = tree()
    Solver(sk, [hi(None), lo("xtip", ["x"], priority=1)], [XA])


def test_rules_can_be_switched_off():
    sk = tree()
    Solver(sk, [hi(["c", "d"]), lo("b", ["a", "b"])], check_rules=False)
    Solver(sk, [hi(None)], [XA], check_rules=False)


# -- the solver stays as it was after a refused task ------------------------------------------


def test_refused_task_leaves_the_solver_unchanged():
    sk = tree()
    solver = Solver(sk, [hi(["c", "d"])])
    before = (solver.tasks, solver.equalities, solver.inequalities)
    q0 = np.full(sk.n_dofs, 0.2)
    step_before, _ = solver.step(q0)
    with pytest.raises(RecruitingError, match="'lo'"):
        solver.add_task(lo("b", ["a", "b"]))
    with pytest.raises(RecruitingError, match="'lo'"):
        solver.add_task(lo("b", ["knee"]))
    with pytest.raises(RecruitingError, match=r"rule \(5\)"):
        solver.add_equality(LinearEquality("cx", {"c": 1.0, "x": -1.0}))
    assert (solver.tasks, solver.equalities, solver.inequalities) == before
    # (The working sets carried from the first step change how the step is found, by
    # round-off, never the step.)
    np.testing.assert_allclose(solver.step(q0)[0], step_before, rtol=0, atol=1e-14)


# -- why the rules matter ---------------------------------------------------------------------


def test_valid_recruiting_keeps_the_higher_task_undisturbed():
    """With the rules met, adding the lower task leaves hi's true first-order change alone."""
    sk = tree()
    q0 = np.array([0.2, -0.3, 0.4, 0.1, -0.2, 0.3])
    kin = sk.forward(q0)
    j = sk.index["tip"]
    J_true = kin.position_jacobian(j, np.zeros(3))
    high = hi(["a", "b", "c", "d", "x"])
    low = lo("xtip", ["x"])
    alone, _ = Solver(sk, [high], [XA]).step(q0)
    both, _ = Solver(sk, [high, low], [XA]).step(q0)
    np.testing.assert_allclose(J_true @ (both - q0), J_true @ (alone - q0), atol=1e-10)
    # Broken rule (4): the lower task drags a through the coupling, behind hi's back.
    high = hi(["b", "c", "d"])
    # (The plain recursion, no trust region: the box would clip both steps alike.)
    plain = dict(check_rules=False, step_box=None, relative_damping=False)
    alone, _ = Solver(sk, [high], [XA], **plain).step(q0)
    both, _ = Solver(sk, [high, low], [XA], **plain).step(q0)
    assert np.linalg.norm(J_true @ (both - alone)) > 1e-3
