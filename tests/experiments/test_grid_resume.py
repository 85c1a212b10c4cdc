"""The periodic grid run in pieces: a task stopped at a checkpoint and resumed (in a new
process) gives the uninterrupted run's numbers bit for bit; a state of another run is refused;
the merge takes each condition as far as all its starts went and names what is missing; the
drift measures and their joint-group breakdown match hand-built trajectories of known drift.
"""

from __future__ import annotations

import gzip
import json
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import grid
from experiments import metrics as mt
from experiments.__main__ import main
from experiments.grid_task import DriftMeter, Simulation, StateError, limit_excess
from solver import kernel
from solver.body.models import build_model

ROOT = Path(__file__).resolve().parents[2]
CONDITION = "spine8_iter1_size0.5_frames4_none"
SMALL = ["--grid-spines", "8", "--grid-iterations", "1", "--grid-sizes", "0.5",
         "--grid-frames", "4", "--jobs", "1", "--no-figures"]
PATHS = ["numpy", *(["compiled"] if kernel.available() else [])]


def _task(out: Path, start: int = 1) -> dict:
    return json.loads(grid.task_path(out, grid.Condition.parse(CONDITION), start).read_text())


def _without_timings(data):
    if isinstance(data, dict):
        return {k: _without_timings(v) for k, v in data.items()
                if k not in ("seconds", "cpu_seconds")}
    if isinstance(data, list):
        return [_without_timings(v) for v in data]
    return data


def _one(out: Path, cycles: int, path: str, start: int = 1, *extra: str) -> list[str]:
    return ["periodic", "--out", str(out), "--condition", CONDITION, "--start", str(start),
            "--cycles", str(cycles), "--kernel-path", path, *SMALL, *extra]


# -- resuming ----------------------------------------------------------------------------------


@pytest.mark.parametrize("path", PATHS)
def test_a_resumed_task_equals_the_uninterrupted_one_bit_for_bit(tmp_path, path):
    whole, pieces = tmp_path / "whole", tmp_path / "pieces"
    assert main(_one(whole, 12, path)) == 0
    assert main(_one(pieces, 10, path)) == 0  # stops at the checkpoint 10 ...
    stopped = _task(pieces)
    assert stopped["cycles"] == 10 and list(stopped["coupled"]["postures"]) == ["10"]
    resumed = subprocess.run(  # ... and goes on in another process, from the saved state only
        [sys.executable, "-m", "experiments", *_one(pieces, 12, path)], cwd=ROOT,
        capture_output=True, text=True, timeout=300, check=False)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    a, b = _task(whole), _task(pieces)
    assert a["kernel_path"] == b["kernel_path"] == path
    assert b["cycles"] == 12 and b["coupled"]["iterations"] == 12 * 4
    assert _without_timings(a) == _without_timings(b)  # every number, to the last bit
    # the end posture, from the JSON floats (repr round-trips doubles exactly)
    for role in ("coupled", "uncoupled"):
        assert np.array_equal(a[role]["postures"]["12"], b[role]["postures"]["12"])


def test_a_state_of_another_solver_is_refused_and_restart_starts_afresh(tmp_path):
    assert main(_one(tmp_path, 10, "numpy")) == 0
    state = grid.state_path(tmp_path, grid.Condition.parse(CONDITION), 1)
    data = pickle.loads(gzip.decompress(state.read_bytes()))
    data["header"]["solver_digest"] = "0123456789abcdef"
    state.write_bytes(gzip.compress(pickle.dumps(data)))
    before = grid.task_path(tmp_path, grid.Condition.parse(CONDITION), 1).read_bytes()
    with pytest.raises(StateError, match="solver_digest '0123456789abcdef'"):
        main(_one(tmp_path, 12, "numpy"))
    assert grid.task_path(tmp_path, grid.Condition.parse(CONDITION), 1).read_bytes() == before
    data["header"]["solver_digest"] = grid.solver_digest()
    state.write_bytes(gzip.compress(pickle.dumps(data)))
    if kernel.available():  # another kernel path: another trajectory
        with pytest.raises(StateError, match="kernel_path 'numpy' \\(here 'compiled'\\)"):
            main(_one(tmp_path, 12, "compiled"))
    state.write_bytes(b"not a state")
    with pytest.raises(StateError, match="cannot read"):
        main(_one(tmp_path, 12, "numpy"))
    assert main(_one(tmp_path, 11, "numpy", 1, "--restart")) == 0
    assert _task(tmp_path)["cycles"] == 11
    # a task whose result is complete needs no state: run again, it is left as it is
    state.unlink()
    done = _task(tmp_path)
    assert main(_one(tmp_path, 11, "numpy")) == 0
    assert _task(tmp_path) == done and not state.exists()


def test_merge_goes_as_far_as_every_start_and_names_the_missing_tasks(tmp_path, capsys):
    assert main(_one(tmp_path, 12, "numpy", 0)) == 0
    assert main(_one(tmp_path, 10, "numpy", 1)) == 0
    capsys.readouterr()
    merge = ["periodic", "--merge", "--out", str(tmp_path), "--cycles", "12", "--starts", "3",
             *SMALL]
    assert main(merge) == 0
    printed = capsys.readouterr().out
    entry = json.loads((tmp_path / "metrics.json").read_text())["periodic_grid"]
    c = entry["conditions"][CONDITION]
    assert c["starts"] == [0, 1] and c["cycles"] == 10 and c["checkpoints"] == [10]
    assert c["verdict"]["cycle"] == 10 and set(c["verdicts"]) == {"10"}
    runs = [_task(tmp_path, k) for k in (0, 1)]
    for role in ("coupled", "uncoupled"):
        for g in mt.JOINT_GROUPS:  # the spread over the starts of each group's drift
            values = [r[role]["drift_groups"]["10"][g] for r in runs]
            assert c[role]["drift_groups"][g]["10"] == {
                "median": pytest.approx(np.median(values)), "min": min(values),
                "max": max(values)}
        trunk = [r[role]["plausibility"]["10"]["trunk_inclination_deg"] for r in runs]
        assert c[role]["plausibility_spread"]["10"]["trunk_inclination_deg"]["max"] == max(trunk)
    cover = json.loads((tmp_path / "grid_coverage.json").read_text())
    assert cover["complete"] == [f"{CONDITION}__start0"]
    assert cover["incomplete"] == {f"{CONDITION}__start1": 10}
    assert cover["missing"] == [f"{CONDITION}__start2"]
    assert f"1 missing ({CONDITION}__start2)" in printed and f"{CONDITION}__start1 at 10" in printed
    assert f"| {CONDITION} | 10 | 2 |" in printed  # the one-row-per-condition table


# -- the measures against hand-built trajectories ------------------------------------------------


def test_joint_groups_cover_every_rotating_bone_once():
    for name in ("coupled8", "uncoupled8", "coupled24", "uncoupled24"):
        model = build_model(name, body="full")
        groups = mt.bone_groups(model)
        placed = [b for bones in groups.values() for b in bones]
        assert sorted(placed) == sorted(mt.rotating_bones(model.skeleton))
        assert set(groups["spine"]) | set(groups["neck_head"]) >= set(mt.spine_bones(model))
        assert "l_elbow" in groups["arms"] and "r_knee" in groups["legs"]
        assert groups["pelvis_root"] == ["humanoid_root"] and "skullbase" in groups["neck_head"]


def test_drift_by_joint_group_of_a_trajectory_with_known_drift():
    """Cycle 1 holds three poses; cycle k turns the left elbow and the right knee (hinges) by
    k * 0.01 and k * 0.02 rad, a thoracic vertebra, the skull, the right shoulder and the
    root by rotation vectors of norm k * 0.03, 0.04, 0.05, 0.06 from rest, and moves the
    root 0.1 m: each group's drift is the angle it was turned by, the rest 0."""
    model = build_model("uncoupled8", body="full")
    sk = model.skeleton
    meter = DriftMeter(model)
    rng = np.random.default_rng(7)
    balls = {"vt6": 0.03, "skullbase": 0.04, "r_shoulder": 0.05, "humanoid_root": 0.06}
    hinges = {"l_elbow": 0.01, "r_knee": 0.02}

    def ball(name: str) -> slice:
        dofs = sk.joint_dofs[sk.index[name]]
        return slice(dofs.stop - 3, dofs.stop)

    ref = []
    for _ in range(3):
        q = sk.zero()
        q[sk.dof_index["l_elbow"]], q[sk.dof_index["r_knee"]] = 0.4 + rng.uniform(0, 0.3), 0.5
        ref.append(q)
    for k in (2, 3, 5):
        rows, groups = [], []
        for q0 in ref:
            q = q0.copy()
            for name, rate in hinges.items():
                q[sk.dof_index[name]] += k * rate
            for name, rate in balls.items():
                axis = rng.normal(size=3)
                q[ball(name)] = k * rate * axis / np.linalg.norm(axis)
            q[sk.dof_index["humanoid_root.tx"]] += 0.1
            row, group = meter.measure(q, meter.rotations(q), q0, meter.rotations(q0))
            rows.append(row)
            groups.append(group)
        want = {"arms": k * (0.01 + 0.05), "legs": k * 0.02, "pelvis_root": k * 0.06,
                "spine": k * 0.03, "neck_head": k * 0.04}
        for g in mt.JOINT_GROUPS:
            assert np.mean([x[g] for x in groups]) == pytest.approx(want[g], abs=1e-12)
        spine_dofs, all_dofs, spine_bones, all_bones = np.mean(rows, axis=0)
        assert spine_bones == pytest.approx(k * 0.03, abs=1e-12)  # vt6 only turned
        assert all_bones == pytest.approx(sum(want.values()), abs=1e-12)
        assert spine_dofs == pytest.approx(k * 0.03, abs=1e-12)  # one rotation vector
        hinge_sq = sum((k * r) ** 2 for r in hinges.values())
        ball_sq = sum((k * r) ** 2 for r in balls.values())
        assert all_dofs == pytest.approx(math.sqrt(hinge_sq + ball_sq + 0.1**2), abs=1e-12)


def test_limit_excess_of_a_pose_outside_its_limits():
    sk = build_model("coupled8", body="full").skeleton
    inside = np.clip(sk.zero(), sk.lower, sk.upper)
    assert limit_excess(sk, inside) == 0.0
    q = inside.copy()
    k = sk.dof_index["l_knee"]
    q[k] = sk.upper[k] + 0.03
    j = sk.dof_index["r_elbow"]
    q[j] = sk.lower[j] - 0.01
    assert limit_excess(sk, q) == pytest.approx(0.03)


def test_a_run_splits_its_whole_body_drift_into_the_groups(tmp_path):
    assert main(_one(tmp_path, 10, "numpy", 0)) == 0
    task = _task(tmp_path, 0)
    for role in ("coupled", "uncoupled"):
        r = task[role]
        assert set(r["drift_groups"]) == set(r["drift"])
        for c, groups in r["drift_groups"].items():
            assert sum(groups.values()) == pytest.approx(r["drift"][c]["all_bones"], rel=1e-12)
        assert r["worst_limit_excess"] <= 1e-8  # hard rows: every frame within the limits
        assert "10" in r["plausibility"] and r["plausibility"]["10"]["dofs_at_limits"] >= 0
        assert set(r["cycle_change"]) == set(r["drift"]) and r["cycle_change"]["10"] > 0


def test_the_settled_cycle_is_where_a_geometric_approach_is_within_the_bake_tolerance():
    """Cycle changes ``d_c = 1e-3 * 0.5**c``: the distance still to go is ``d_c / (1 - 0.5)``,
    within 1e-6 from the first ``c`` with ``2e-3 * 0.5**c <= 1e-6``, ``c = ceil(log2 2000)``."""
    sim = Simulation.__new__(Simulation)  # only the settling bookkeeping
    sim._last_change, sim.cycle_change, sim.settled_cycle = None, {}, None
    for c in range(2, 40):
        sim._settle(c, 1e-3 * 0.5**c, measure=c == 5)
    assert sim.settled_cycle == math.ceil(math.log2(2000))
    assert sim.cycle_change == {"5": 1e-3 * 0.5**5}
    growing = Simulation.__new__(Simulation)
    growing._last_change, growing.cycle_change, growing.settled_cycle = None, {}, None
    for c in range(2, 40):  # a change that does not shrink never settles
        growing._settle(c, 1e-9 * c, measure=False)
    assert growing.settled_cycle is None


def _numbers(data, path=""):
    """Every number of a result, by its path (timings and the orbit's cycle left out)."""
    if isinstance(data, dict):
        for k, v in data.items():
            if k not in ("seconds", "cpu_seconds", "orbit_cycle"):
                yield from _numbers(v, f"{path}/{k}")
    elif isinstance(data, list):
        for k, v in enumerate(data):
            yield from _numbers(v, f"{path}/{k}")
    elif isinstance(data, (int, float)) and not isinstance(data, bool):
        yield path, data


def test_an_exact_orbit_repeated_gives_the_numbers_of_solving_every_cycle(monkeypatch):
    """With the pull to rest the base eight settles on an orbit exact to round-off; its cycles
    repeated from there give the numbers of solving all 40 cycles, to 1e-10."""
    condition = grid.Condition.parse("spine8_iter3_size0.5_frames30_rest")
    runs = {}
    for mode, change in (("repeated", 1e-12), ("solved", -1.0)):
        monkeypatch.setattr("experiments.grid_task.ORBIT_CHANGE", change)
        sim = Simulation(condition.models[0], condition, 1, path="numpy")
        sim.advance(40, marks=(40,))
        runs[mode] = sim.result()
    repeated, solved = runs["repeated"], runs["solved"]
    assert solved["orbit_cycle"] is None
    assert repeated["settled_cycle"] < repeated["orbit_cycle"] < 40  # repeated from there on
    assert repeated["iterations"] == solved["iterations"] == 40 * 30 * 3
    a, b = dict(_numbers(repeated)), dict(_numbers(solved))
    assert set(b) <= set(a)  # the repeated run measures the orbit's cycle too
    worst = max(abs(a[k] - b[k]) for k in b)
    assert worst <= 1e-10, worst
    assert solved["cycle_change"]["40"] <= 1e-12  # the solved cycles do repeat
