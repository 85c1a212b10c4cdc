"""The periodic grid at a reduced size: the command runs, its keys are there, a farm's
one-task runs merge into the same result, and the posture measures match geometry.

The verdict itself is not checked here (it is what the full-size run reports,
docs/experiments.md); only that it is computed from the distributions it names.
"""

from __future__ import annotations

import inspect
import json
import math

import numpy as np
import pytest

from experiments import grid, grid_task
from experiments import plausibility as pl
from experiments.__main__ import main
from experiments.periodic import simulate as periodic_simulate
from solver.body.models import build_model
from solver.solve import Solver

CONDITION = "spine8_iter1_size0.5_frames8_none"
SMALL = [
    "--cycles", "3", "--starts", "2", "--grid-spines", "8", "--grid-iterations", "1",
    "--grid-sizes", "0.5", "--grid-frames", "8", "--grid-postures", "none,cyclic",
    "--jobs", "1", "--no-figures",
]  # fmt: skip


# -- conditions --------------------------------------------------------------------------------


def test_condition_names_round_trip_and_bad_names_are_explained():
    for c in grid.conditions():
        assert grid.Condition.parse(c.name) == c
    assert len(grid.conditions()) == 2 * 3 * 2 * 2  # spines, iterations, sizes, speeds
    c = grid.Condition.parse("spine24_iterconv_size0.5_frames60_rest")
    assert (c.spine, c.iterations, c.size, c.frames, c.posture) == (
        24,
        "converged",
        0.5,
        60,
        "rest",
    )
    assert c.models == ("coupled24", "uncoupled24")
    for bad in ("spine8_iter3", "spine9_iter3_size0.5_frames30_none", "x_y_z_w_v"):
        with pytest.raises(ValueError, match="condition name"):
            grid.Condition.parse(bad)
    with pytest.raises(ValueError, match="posture"):
        grid.Condition(posture="sideways")


def test_perturbed_starts_are_seeded_shared_by_name_and_within_limits():
    c8, u8 = build_model("coupled8"), build_model("uncoupled8")
    assert np.all(grid.perturbed_start(c8, 0) == 0.0)
    a, b = grid.perturbed_start(c8, 1), grid.perturbed_start(u8, 1)
    assert np.array_equal(a, grid.perturbed_start(c8, 1))
    assert not np.array_equal(a, grid.perturbed_start(c8, 2))
    shared = [n for n in c8.skeleton.dof_names if n.startswith(("l_", "r_"))]
    for name in shared:  # limbs: the same perturbation in both spine models
        assert a[c8.skeleton.dof_index[name]] == b[u8.skeleton.dof_index[name]]
    sk = c8.skeleton
    assert np.all((a >= sk.lower) & (a <= sk.upper))
    assert np.all(a[sk.dof_is_linear] == 0.0)


#: How far (deg) a perturbed start's warm-up may end from the rest start's trunk inclination:
#: the coupled 24-vertebra body ends 4.5 and 11.5 deg from it (starts 1 and 2, both kernel
#: paths; the uncoupled body 7.8 and 6.2), and folded forward, 79 and 76 deg from it, where a
#: level whose target was clamped shrank its damping on a gain of 0.81-0.87 of its model's.
WARM_UP_SPREAD = 20.0


@pytest.mark.parametrize("path", ["compiled", "numpy"])
def test_a_perturbed_coupled24_warm_up_stands_near_the_rest_warm_up(path):
    """A 0.05 rad perturbation of the start does not send the 24-vertebra coupled body's
    warm-up (300 iterations at phase 0) into a forward fold: its trunk ends within
    ``WARM_UP_SPREAD`` of the rest start's, every level met."""
    condition = grid.Condition.parse("spine24_iter1_size0.5_frames30_none")
    trunks = []
    for start in (0, 1, 2):
        sim = grid_task.Simulation("coupled24", condition, start, path=path)
        assert all(e <= grid_task.TOLERANCE for e in sim.warmup["errors"].values())
        trunks.append(sim.start_plausibility["trunk_inclination_deg"])
    assert max(abs(t - trunks[0]) for t in trunks[1:]) <= WARM_UP_SPREAD, trunks


# -- posture measures against geometry ---------------------------------------------------------


def test_posture_measures_at_rest_and_for_a_lumbosacral_flexion():
    model = build_model("coupled8")
    sk = model.skeleton
    rest = pl.posture(model, sk.zero())
    assert rest["trunk_inclination_deg"] == pytest.approx(0.0, abs=1e-9)
    assert rest["head_height"] == pytest.approx(1.0)
    assert rest["gaze_pitch_deg"] == pytest.approx(0.0, abs=1e-9)
    # knees and elbows straight: at their lower bound (0) in the T-pose
    assert rest["limit_nearness"] == pytest.approx(1.0) and rest["dofs_at_limits"] == 4
    theta = 0.3
    q = sk.zero()
    q[sk.dof_index["vl5.sx"]] = theta  # everything above vl5 turns rigidly about it
    bent = pl.posture(model, q)
    z5 = sk.forward(sk.zero()).positions[sk.index["vl5"]][2]
    assert bent["trunk_inclination_deg"] == pytest.approx(math.degrees(theta))
    assert bent["gaze_pitch_deg"] == pytest.approx(-math.degrees(theta))
    head = z5 + (model.height - z5) * math.cos(theta)
    assert bent["head_height"] == pytest.approx(head / model.height)
    assert pl.is_plausible(rest) and not pl.is_plausible({**rest, "head_height": 0.8})


def test_limit_nearness_counts_a_joint_at_its_bound():
    model = build_model("uncoupled8")
    sk = model.skeleton
    q = 0.5 * (
        np.where(np.isfinite(sk.lower), sk.lower, 0) + np.where(np.isfinite(sk.upper), sk.upper, 0)
    )
    assert pl.limit_nearness(model, q) == (pytest.approx(0.0), 0)
    q[sk.dof_index["l_hip.rx"]] = sk.upper[sk.dof_index["l_hip.rx"]]
    assert pl.limit_nearness(model, q) == (pytest.approx(1.0), 1)


# -- the command ---------------------------------------------------------------------------------


def test_grid_command_writes_the_distributions(tmp_path):
    assert main(["periodic", "--grid", "--out", str(tmp_path), *SMALL]) == 0
    data = json.loads((tmp_path / "metrics.json").read_text())["periodic_grid"]
    assert data["settings"]["cycles"] == 3 and data["settings"]["checkpoints"] == [3]
    default = inspect.signature(Solver).parameters["inequality_method"].default
    assert data["settings"]["inequality_method"] == default
    entry = data["conditions"][CONDITION]
    assert entry["starts"] == [0, 1]
    for role in ("coupled", "uncoupled"):
        r = entry[role]
        for m in grid.DRIFT_MEASURES:
            d = r["drift"][m]["3"]
            assert set(d) == {"median", "min", "max"}
            assert 0.0 <= d["min"] <= d["median"] <= d["max"]
        for key in ("trunk_inclination_deg", "head_height", "gaze_pitch_deg", "limit_nearness"):
            assert key in r["plausibility"]["3"]
        assert r["iterations_per_frame"] == 1.0
    assert set(data["conditions"]) == {CONDITION, CONDITION.replace("none", "cyclic")}
    v = entry["verdict"]
    c, u = entry["coupled"]["drift"], entry["uncoupled"]["drift"]
    less = all(c[m]["3"]["median"] < u[m]["3"]["median"] for m in ("spine_bones", "all_bones"))
    assert v["coupled_drifts_less"] == less and v["cycle"] == 3
    assert v["claim_holds"] == (less and v["coupled_plausible"] and not v["uncoupled_plausible"])

    # start 0 is the periodic experiment's own run (same tasks, same step): the same drift
    ref = periodic_simulate("coupled8", cycles=3, frames=8, iterations=1, progress=False)
    task = json.loads(grid.task_path(tmp_path, grid.Condition.parse(CONDITION), 0).read_text())
    assert ref["drift"]["spine_dofs"][2] == pytest.approx(
        task["coupled"]["drift"]["3"]["spine_dofs"]
    )

    # a farm: one task per condition and start, then --merge: the same entry
    farm = tmp_path / "farm"
    small = [a for a in SMALL if a not in ("--starts", "2", "--grid-postures", "none,cyclic")]
    for start in (1, 0):
        args = ["periodic", "--out", str(farm), "--condition", CONDITION, "--start", str(start)]
        assert main([*args, *small]) == 0
    assert not (farm / "metrics.json").exists()  # a task does not merge
    assert main(["periodic", "--merge", "--out", str(farm), "--no-figures"]) == 0
    merged = json.loads((farm / "metrics.json").read_text())["periodic_grid"]
    assert merged["conditions"][CONDITION]["coupled"]["drift"] == entry["coupled"]["drift"]
    assert merged["conditions"][CONDITION]["verdict"] == v


def test_grid_options_are_checked(tmp_path, capsys):
    assert main(["periodic", "--list-conditions", "--grid-spines", "8", "--grid-frames", "30"]) == 0
    names = capsys.readouterr().out.split()
    assert len(names) == 3 * 2 and all(grid.Condition.parse(n).spine == 8 for n in names)
    with pytest.raises(SystemExit):
        main(["balance", "--grid", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="--start needs --condition"):
        main(["periodic", "--grid", "--out", str(tmp_path), "--start", "1", "--cycles", "3"])
    # the solver's method, recorded per task; merging two methods is refused
    one = ["periodic", "--out", str(tmp_path), "--condition", CONDITION, "--start", "0"]
    assert main([*one, "--cycles", "2", "--inequality-method", "clamping", "--no-figures"]) == 0
    task = json.loads(grid.task_path(tmp_path, grid.Condition.parse(CONDITION), 0).read_text())
    assert task["inequality_method"] == task["uncoupled"]["inequality_method"] == "clamping"
    other = dict(task, inequality_method="exact", start=1)
    grid.write_task(tmp_path, other)
    with pytest.raises(ValueError, match="solver methods"):
        main(["periodic", "--merge", "--out", str(tmp_path), "--no-figures"])
    with pytest.raises(ValueError, match="no grid task"):
        main(["periodic", "--merge", "--out", str(tmp_path / "empty")])
