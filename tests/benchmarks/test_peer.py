"""The peer benchmark against mink: MuJoCo agrees with our kinematics before anything is timed,
the maps between the parameterisations match MuJoCo's own, mink keeps our constraints, and the
report has every figure (speed is measured, never asserted).

Needs requirements/peer.txt (``tools/dev.sh peer`` makes .venv-peer/); skipped without it,
except where ``COUPLED_SPINE_REQUIRE_PEER`` is set (``tools/dev.sh test`` runs it there), so a
broken peer environment fails instead of skipping.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os

import numpy as np
import pytest

if os.environ.get("COUPLED_SPINE_REQUIRE_PEER"):
    # Fail, not skip, where the peer environment is required.
    import mink
    import mujoco

mujoco = pytest.importorskip(
    "mujoco", reason="the peer benchmark needs mujoco (requirements/peer.txt, tools/dev.sh peer)"
)
mink = pytest.importorskip(
    "mink", reason="the peer benchmark needs mink (requirements/peer.txt, tools/dev.sh peer)"
)

from benchmarks import peer as peer_bench  # noqa: E402
from benchmarks.mjcf import export  # noqa: E402
from solver import kernel  # noqa: E402
from solver.body.models import SPINES, build_model  # noqa: E402
from solver.constraints import compile_rows  # noqa: E402


@pytest.mark.parametrize("spine", SPINES)
def test_mujoco_puts_every_site_where_we_do(spine):
    model = build_model(spine, "full")
    configurations = peer_bench.random_configurations(model, 10, seed=1)
    errors = peer_bench.site_errors(model, "ball", configurations)
    assert errors["site_m"] < peer_bench.AGREEMENT
    assert errors["com_m"] < peer_bench.AGREEMENT  # the tiny masses move it < 1e-11 m


def test_two_hinges_do_not_make_a_swing():
    """Why swings are balls: two hinges about the swing axes miss the sites by centimetres
    within the joints' own ranges (and agree where there is no swing joint)."""
    configurations = peer_bench.random_configurations(build_model("coupled8", "full"), 10)
    coupled = peer_bench.site_errors(build_model("coupled8", "full"), "hinges", configurations)
    assert coupled["site_m"] > 1e-2
    model = build_model("uncoupled8", "full")
    configurations = peer_bench.random_configurations(model, 10)
    assert peer_bench.site_errors(model, "hinges", configurations)["site_m"] < 1e-9


def test_tangent_map_matches_mujoco_integration():
    model = build_model("coupled24", "full")
    ex = export(model.skeleton, model.sites, model.equalities, model.name)
    mj = mujoco.MjModel.from_xml_string(ex.xml)
    qpos = ex.qpos(np.random.default_rng(2).uniform(-0.5, 0.5, model.skeleton.n_dofs))
    M, _, T = ex.tangent_map(qpos)
    eps = 1e-6
    for k in range(mj.nv):
        e = np.zeros(mj.nv)
        e[k] = eps
        plus, minus = qpos.copy(), qpos.copy()
        mujoco.mj_integratePos(mj, plus, e, 1.0)
        mujoco.mj_integratePos(mj, minus, -e, 1.0)
        np.testing.assert_allclose((ex.q(plus) - ex.q(minus)) / (2 * eps), M[:, k], atol=1e-7)
        twist = (ex.tangent_map(plus)[1] - ex.tangent_map(minus)[1]) / (2 * eps)
        np.testing.assert_allclose(twist, T[:, k], atol=1e-7)


def test_mjcf_joint_equalities_are_ours():
    """MuJoCo's residual of each written equality is ours, on and off the constraint."""
    model = build_model("coupled24", "full")
    ex = export(model.skeleton, model.sites, model.equalities, model.name)
    mj = mujoco.MjModel.from_xml_string(ex.xml)
    data = mujoco.MjData(mj)
    C, _, _ = compile_rows(model.skeleton, ex.joint_equalities)
    q = np.random.default_rng(3).uniform(-0.3, 0.3, model.skeleton.n_dofs)
    data.qpos[:] = ex.qpos(q)
    mujoco.mj_kinematics(mj, data)
    mujoco.mj_makeConstraint(mj, data)
    rows = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert rows.sum() == len(ex.joint_equalities) > 0
    # MuJoCo's residual: q1 - (a1 q2), ours c1 q1 + c2 q2: the same up to the factor c1
    c1 = np.array([next(iter(eq.coeffs.values())) for eq in ex.joint_equalities])  # joint1
    np.testing.assert_allclose(data.efc_pos[rows] * c1, C @ q, atol=1e-12)


@pytest.fixture(scope="module")
def mink_run():
    """coupled8, the paper's goals, a few mink steps."""
    model = build_model("coupled8", "full")
    solver, q0 = peer_bench.balance_problem(model, 1.0)
    peer = peer_bench.build_peer(model, solver, q0, peer_bench.WEIGHTINGS["1e2/1e1/1/1e-1"])
    q, steps, _ = peer_bench.converge_mink(peer, q0, 8)
    return model, solver, q0, peer, q, steps


def test_mink_keeps_our_coupling_limits_and_swings(mink_run):
    model, _, _, peer, q, steps = mink_run
    assert steps == 8
    # Held to first order at each step: what the step's curvature leaves (3e-7 after these
    # 8 steps) the next step corrects; converged runs end near 1e-16.
    residuals = peer_bench.constraint_residuals(model, q)
    assert residuals["equality"] < 1e-5
    assert residuals["violation"] < 1e-4  # limits linearised at each step, as mink's own
    _, twists, _ = peer.exported.tangent_map(peer.configuration.q)
    assert np.max(np.abs(twists)) < 1e-5
    # mink's own sites are where our kinematics puts them at the converted configuration
    kin = model.skeleton.forward(q)
    data = peer.configuration.data
    for site, (joint, point) in model.sites.items():
        ours = kin.point(model.skeleton.index[joint], np.asarray(point))
        np.testing.assert_allclose(data.site_xpos[peer.mj.site(site).id], ours, atol=1e-9)


def test_mink_moves_towards_the_goals(mink_run):
    _, solver, q0, _, q, _ = mink_run
    before, after = peer_bench.task_errors(solver, q0), peer_bench.task_errors(solver, q)
    assert sum(after.values()) < 0.5 * sum(before.values())


def test_reach_scales_the_middle_goals_only():
    model = build_model("uncoupled8", "full")
    paper, q0 = peer_bench.balance_problem(model, 1.0)
    far, _ = peer_bench.balance_problem(model, 2.0)
    start = peer_bench.task_errors(paper, q0)
    moved = peer_bench.task_errors(far, q0)
    for t in paper.tasks:
        factor = 2.0 if t.priority == peer_bench.MIDDLE else 1.0
        assert moved[t.name] == pytest.approx(factor * start[t.name], rel=1e-12), t.name


def test_report_has_every_figure():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        args = ["--json", "--models", "coupled8", "--steps", "3", "--repeats", "1", "--sets", "1"]
        assert peer_bench.main([*args, "--reaches", "2"]) == 0
    report = json.loads(out.getvalue())
    assert report["machine"]["mink"] and report["machine"]["mujoco"]
    (entry,) = report["models"]
    assert entry["agreement"]["ball"]["site_m"] < peer_bench.AGREEMENT
    (scenario,) = entry["scenarios"]
    assert scenario["reach"] == 2.0
    rows = scenario["rows"]
    names = [r["solver"] for r in rows]
    assert names[0].startswith("ours")
    # Ours on the compiled kernel too, where it loads.
    ours = 2 if kernel.available() else 1
    assert names[1].startswith("ours (compiled kernel") == (ours == 2)
    assert len(names) == ours + len(peer_bench.WEIGHTINGS) * len(peer_bench.LM_DAMPINGS)
    for r in rows:
        assert r["steps"] == 3
        for key in ("ms_per_step", "ratio_to_ours", "last_step"):
            assert math.isfinite(r[key]) and r[key] > 0
        for key in ("com_m", "feet_m", "reach_m", "head_rad", "equality_residual", "violation"):
            assert math.isfinite(r[key]) and r[key] >= 0
        assert set(r["task_errors"]) == {
            t.name for t in peer_bench.balance_problem(build_model("coupled8", "full"))[0].tasks
        }
    solutions = {(r["goals"], r["solver"][:4]): r for r in entry["solutions"]}
    assert set(solutions) == {(g, s) for g in ("paper", "reachable") for s in ("ours", "mink")}
    for r in solutions.values():
        assert r["sets"] == 1 and 0.0 <= r["share_met"] <= 1.0
        if r["met"]:
            assert 0 < r["median_steps"] <= peer_bench.SOLUTION_STEPS and r["median_cpu_ms"] > 0
    # Ours holds every limit and coupling exactly where it meets the goals.
    assert solutions[("paper", "ours")]["violation"] <= 1e-9
