"""The experiments of the paper's section 5, run at a reduced size through the command line,
and the paper's qualitative claims checked on the computed values.

- coupled spines keep their coupling equalities (to 1e-9) at every posture;
- inside a spine region the coupled spine never changes its torsion direction (nor its
  flexion or lateral bending sign), while the uncoupled one does (balance);
- over the same cycles of a periodic task, the coupled spine drifts less in joint space than
  the uncoupled one.

The metrics themselves are checked against independent computations first.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import metrics as mt
from experiments.__main__ import main
from solver.body.models import build_model
from solver.rotations import exp_map, log_map

EQUALITY_TOL = 1e-9
#: Cycles of the reduced periodic run.  The coupled spine settles on its limit cycle within
#: about 20 cycles while the uncoupled one keeps drifting for hundreds (docs/experiments.md):
#: 100 cycles separate them by a factor of about 2; 20 would not (at 10-20 cycles the two
#: drifts are about equal).
PERIODIC_CYCLES = 100


# -- the metrics ------------------------------------------------------------------------------


def test_sign_changes_inside_and_between_regions():
    values = [0.1, 0.2, -0.1, 0.0005, -0.3, 0.2, 0.1, -0.1]
    regions = ["a", "a", "a", "a", "b", "b", "c", "c"]
    # 0.2 -> -0.1 inside a; 0.0005 skipped; -0.1 -> -0.3 same sign; -0.3 -> 0.2 inside b;
    # 0.2 -> 0.1 (b -> c) same sign; 0.1 -> -0.1 inside c.
    assert mt.sign_changes(values, regions) == {"inside": 3, "between": 0, "total": 3}
    assert mt.sign_changes([0.1, -0.1], ["a", "b"]) == {"inside": 0, "between": 1, "total": 1}
    assert mt.sign_changes([0.1, -0.1, 0.1], threshold=0.2)["total"] == 0
    assert mt.sign_changes([])["total"] == 0


def test_spine_angles_are_the_coupled_joint_values():
    """For a swing + twist bone, swing_twist gives back the joints' own values exactly."""
    model = build_model("coupled24", body="spine")
    sk = model.skeleton
    rng = np.random.default_rng(3)
    q = rng.uniform(-0.3, 0.3, sk.n_dofs)
    angles = mt.spine_angles(model, q)
    for i, bone in enumerate(mt.spine_bones(model)):
        assert angles[i, 0] == pytest.approx(q[sk.dof_index[bone + ".sx"]], abs=1e-12)
        assert angles[i, 1] == pytest.approx(q[sk.dof_index[bone + ".sz"]], abs=1e-12)
        twist = q[sk.dof_index[bone + ".twist"]] if bone + ".twist" in sk.dof_index else 0.0
        assert angles[i, 2] == pytest.approx(twist, abs=1e-12)


def test_rotation_angles_match_the_log_map():
    rng = np.random.default_rng(5)
    v = rng.normal(size=(20, 3)) * rng.uniform(0.0, 3.0, size=(20, 1))
    w = v + rng.normal(scale=1e-6, size=(20, 3)) * (np.arange(20) % 2)[:, None]
    A, B = exp_map(v), exp_map(w)
    expected = [np.linalg.norm(log_map(a.T @ b)) for a, b in zip(A, B, strict=True)]
    assert np.allclose(mt.rotation_angles(A, B), expected, atol=1e-9)


def test_equality_residual_sees_a_broken_coupling():
    model = build_model("coupled8", body="full")
    q = model.skeleton.zero()
    assert mt.equality_residual(model, q) == 0.0
    q[model.skeleton.dof_index["vl3.sx"]] = 0.1  # vl5.sx stays 0: the lumbar coupling breaks
    assert mt.equality_residual(model, q) > 1e-3


# -- the experiments, through the command line -------------------------------------------------


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiments")
    assert main(["isolated", "--out", str(out)]) == 0
    assert main(["balance", "--out", str(out)]) == 0
    assert main(["periodic", "--out", str(out), "--cycles", str(PERIODIC_CYCLES)]) == 0
    return out, json.loads((out / "metrics.json").read_text())


def test_every_experiment_writes_its_figures_and_metrics(results):
    out, data = results
    assert set(data) == {"isolated", "balance", "periodic"}
    for name in (
        "isolated_postures",
        "isolated_convergence",
        "isolated_swing",
        "balance_postures",
        "balance_torsion",
        "balance_convergence",
        "periodic_postures",
        "periodic_drift",
    ):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for model in ("coupled24", "uncoupled24"):
        m = data["isolated"][model]
        assert set(m["final_errors"]) == {"high", "low"}
        assert m["iterations"] == len(m["history"]["step_norm"]) > 0
        assert m["median_seconds_per_iteration"] > 0
    periodic = data["periodic"]
    assert periodic["settings"]["cycles"] == PERIODIC_CYCLES
    for model in ("coupled8", "uncoupled8"):
        for measure in ("spine_dofs", "all_dofs", "spine_bones", "all_bones"):
            drift = periodic[model]["drift"][measure]
            assert len(drift) == PERIODIC_CYCLES and drift[0] == 0.0


def test_isolated_coupled_spine_keeps_equalities_and_its_shape(results):
    iso = results[1]["isolated"]
    coupled, uncoupled = iso["coupled24"], iso["uncoupled24"]
    assert coupled["equality_residual"] <= EQUALITY_TOL
    assert coupled["inequality_excess"] <= EQUALITY_TOL
    # The high-priority orientation is met by both; the conflicting low-priority position
    # is met less well with coupling (paper 5.1: fewer dofs, "the final error does not
    # converge to zero").
    assert coupled["final_errors"]["high"] < 1e-6
    assert uncoupled["final_errors"]["high"] < 1e-6
    assert coupled["final_errors"]["low"] > 2 * uncoupled["final_errors"]["low"]
    # Curvature and torsion keep their sign inside every region with coupling.  (The
    # uncoupled spine's sign changes here come and go with the solver on angles of a few
    # degrees or less: not asserted.)
    for component in ("flexion", "lateral"):
        assert coupled["curvature_sign_changes"][component]["inside"] == 0
    assert coupled["torsion_direction_changes"]["inside"] == 0
    # The uncoupled spine bends in a few vertebrae: its largest jump of angle between
    # neighbours of a region is several times the coupled one's (paper Fig. 4 and 6).
    for component in ("flexion", "lateral"):
        steps = {m: iso[m]["largest_step_inside"][component] for m in iso if m != "settings"}
        assert steps["uncoupled24"] > 2 * steps["coupled24"], (component, steps)


def test_balance_coupled_spine_never_changes_torsion_direction_inside_a_region(results):
    bal = results[1]["balance"]
    coupled, uncoupled = bal["coupled8"], bal["uncoupled8"]
    assert coupled["equality_residual"] <= EQUALITY_TOL
    assert coupled["inequality_excess"] <= EQUALITY_TOL
    # Balance and the standing foot (highest and high priority) hold in both.
    for m in (coupled, uncoupled):
        assert m["final_errors"]["highest"] < 1e-3
        assert m["final_errors"]["high"] < 2e-3
    assert coupled["torsion_direction_changes"]["inside"] == 0
    for component in ("flexion", "lateral"):
        assert coupled["curvature_sign_changes"][component]["inside"] == 0
    assert uncoupled["torsion_direction_changes"]["inside"] >= 1  # paper Fig. 8 (middle)
    twist = np.asarray(coupled["spine"]["twist"])
    regions = coupled["spine"]["regions"]
    for region in set(regions):
        inside = twist[[r == region for r in regions]]
        inside = inside[np.abs(inside) >= mt.THRESHOLD]
        assert np.all(inside > 0) or np.all(inside < 0)


def test_periodic_coupled_spine_drifts_less(results):
    per = results[1]["periodic"]
    coupled, uncoupled = per["coupled8"], per["uncoupled8"]
    assert coupled["equality_residual_max"] <= EQUALITY_TOL  # at every frame of every cycle
    assert coupled["inequality_excess_max"] <= EQUALITY_TOL
    assert coupled["frames_with_torsion_change_inside"] == 0
    assert coupled["frames_with_curvature_change_inside"] == 0
    # The tasks are followed: balance and feet at every frame.
    for m in (coupled, uncoupled):
        assert m["worst_errors"]["highest"] < 1e-2
        assert m["worst_errors"]["high"] < 1e-2
    half = PERIODIC_CYCLES // 2
    for measure in ("spine_dofs", "spine_bones"):
        c = np.mean(coupled["drift"][measure][half:])
        u = np.mean(uncoupled["drift"][measure][half:])
        assert c < u, (measure, c, u)
        assert coupled["drift"][measure][-1] < uncoupled["drift"][measure][-1], measure
