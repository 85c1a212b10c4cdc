"""The add-on benchmark runs and reports every figure (its speed is measured, never asserted)."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("bpy")

ARGS = ("--quick", "--json", "--repeats", "1", "--frames", "3", "--short-cycles", "1",
        "--cycles", "2")


@pytest.fixture(scope="module")
def report(benchmark_report) -> dict:
    return benchmark_report("benchmarks.addon", *ARGS)


def _positive(row: dict, *keys: str) -> None:
    for key in keys:
        value = row[key]
        assert isinstance(value, int | float) and math.isfinite(value) and value > 0, (key, row)


def test_versions(report):
    assert {"python", "numpy", "bpy"} <= set(report["machine"])


def test_live_spine_against_blender_ik(report):
    ours, blender = report["spine"]
    assert ours["case"].startswith("coupled spine") and blender["case"].startswith("Blender")
    _positive(report["empty"], "ms_per_frame")
    for row in (ours, blender):
        _positive(row, "ms_per_frame", "net_ms_per_frame", "frames", "goal_distance_max_mm")
    _positive(ours, "solve_ms", "solver_ms", "around_solver_ms", "handler_ms", "mean_iterations",
              "ratio_to_blender_ik", "handler_ratio_to_blender_ik")
    assert ours["solver_ms"] < ours["solve_ms"]


def test_the_floor_handler_replays_our_poses(report):
    """The floor handler on the spine and each coupled humanoid at the defaults:
    it writes the poses our live solve gave, so its goals are as far as ours."""
    floors = {r["model"]: r for r in report["floor"]}
    assert set(floors) == {"coupled24/spine", "coupled8/full"}  # --quick: the 8-bone spines
    ours = {r["model"]: r for r in [report["spine"][0], *report["full"]]}
    for model, floor in floors.items():
        _positive(floor, "ms_per_frame", "net_ms_per_frame", "distance_mm")
        _positive(ours[model], "handler_ratio_to_floor", "frame_ratio_to_floor")
        distance = ours[model].get("goal_distance_mm", ours[model].get("hand_distance_mm"))
        assert abs(floor["distance_mm"] - distance) < 0.05, (model, floor, distance)


def test_live_full_humanoid(report):
    rows = {r["model"]: r for r in report["full"]}
    band = "coupled8/full, damping band 0.2"
    assert {"coupled8/full", "uncoupled8/full", band, "un" + band} <= set(rows)
    for row in rows.values():
        assert row["levels"] == 4
        _positive(row, "ms_per_frame", "net_ms_per_frame", "solve_ms", "solver_ms",
                  "handler_ms", "mean_iterations")
        assert row["solver_ms"] < row["solve_ms"]
    _positive(rows["coupled8/full"], "ratio_to_uncoupled")
    _positive(rows[band], "ratio_to_uncoupled")
    # The band takes no more iterations on the same goal path (fewer over a whole cycle: 1.9
    # against 2.2 a frame; these 3 frames take 2 either way at the 1 mm Live Tolerance).
    assert rows[band]["mean_iterations"] <= rows["coupled8/full"]["mean_iterations"]
    # Live Tolerance (1 mm) against Tolerance (0.1 mm): fewer iterations, each within its own.
    tight = rows["coupled8/full, live tolerance 0.1 mm"]
    assert tight["mean_iterations"] > rows["coupled8/full"]["mean_iterations"]
    for row, tolerance_mm in ((rows["coupled8/full"], 1.0), (tight, 0.1)):
        _positive(row, "hand_distance_mm", "hand_distance_max_mm")
        assert row["hand_distance_max_mm"] <= tolerance_mm * 1.001


def test_bake(report):
    rows = report["bake"]
    assert [r["mode"] for r in rows] == ["every frame"] * 2 + ["repeat settled"] * 2
    for short, long in (rows[:2], rows[2:]):
        assert long["frames"] == 2 * short["frames"]
        for row in (short, long):
            _positive(row, "frames", "keys", "seconds", "frames_per_second",
                      "frames_per_cpu_second", "tracemalloc_peak_mb", "peak_bytes_per_frame",
                      "peak_bytes_per_key")
            assert row["rss_growth_mb"] >= 0  # the maximum resident set need not grow
            assert 0 < row["solved_frames"] <= row["frames"]
            _positive(row, "solver_ms_per_frame", "other_ms_per_frame",
                      "iterations_per_solved_frame")
            # The solver's part is within the bake's time (the other part is positive).
            per_frame = 1e3 * row["seconds"] / row["frames"]
            assert row["solver_ms_per_frame"] < per_frame
        _positive(long, "peak_growth_vs_keys")
    # Solving every frame solves every frame; two cycles are too few to settle.
    assert all(r["solved_frames"] == r["frames"] and r["repeat_start"] is None for r in rows)


def test_out_of_reach_and_conflicting_goals(report):
    rows = report["reach"]
    cases = {(r["case"], r["saddle_escape"]) for r in rows}
    assert cases == {(c, e) for c in ("reachable", "both hands beyond reach",
                                      "two goals on one hand") for e in (True, False)}
    for row in rows:
        _positive(row, "ms_per_frame", "solve_ms", "solver_ms", "ratio_to_reachable")
        assert row["solver_shares"] and 0 < sum(row["solver_shares"].values()) <= 1.001


def test_against_blender_ik_and_bake_action_on_each_path(report):
    """Part 5: ours on every path that loads beside Blender's IK (live) and its Bake Action;
    both paths solve the same frames the same way (same iterations, same distances)."""
    targets = report["targets"]
    paths = targets["paths"]
    assert paths[0] == "numpy" and set(paths) <= {"numpy", "kernel"}
    live = targets["live"]
    by = {(r["case"], r["model"], r.get("path")): r for r in live}
    for model, blender in (("coupled24/spine", "Blender IK constraint"),
                           ("coupled8/full", "Blender IK constraints")):
        _positive(by[(blender, model, None)], "ms_per_frame", "net_ms_per_frame")
        floor = by[("floor handler", model, "-")]
        _positive(floor, "net_ms_per_frame", "ratio_to_blender_ik")
        case = "coupled spine (live)" if model.endswith("spine") else "full humanoid (live)"
        rows = [by[(case, model, path)] for path in paths]
        for row in rows:
            _positive(row, "net_ms_per_frame", "solve_ms", "solver_ms", "around_solver_ms",
                      "ratio_to_blender_ik")
            # The frame outside the add-on's handler, and the handler beside its solves.
            assert row["solve_ms"] < row["in_handler_ms"] < row["ms_per_frame"]
            assert row["blender_eval_ms"] == row["net_ms_per_frame"] - row["in_handler_ms"]
            assert row["handler_lines_ms"] == row["in_handler_ms"] - row["solve_ms"]
            if row["path"] == "kernel":
                _positive(row, "kernel_ms", "solver_python_ms")
                assert row["kernel_ms"] < row["solver_ms"]
        assert len({r["mean_iterations"] for r in rows}) == 1
        distance = "goal_distance_mm" if model.endswith("spine") else "hand_distance_mm"
        assert max(r[distance] for r in rows) - min(r[distance] for r in rows) < 1e-3
    keyed = by[("full humanoid (live), a keyed bone", "coupled8/full", paths[-1])]
    _positive(keyed, "net_ms_per_frame", "solve_ms", "solver_ms", "ratio_to_blender_ik",
              "mean_iterations")
    assert keyed["converged_fraction"] == 1.0
    theirs, *ours = targets["bake"]
    assert theirs["case"].startswith("Blender Bake Action")
    _positive(theirs, "frames", "keys", "seconds", "frames_per_second")
    assert [r["path"] for r in ours] == paths * 2  # at Tolerance (0.1 mm), at 1 mm
    for row, tolerance_mm in zip(ours, [0.1] * len(paths) + [1.0] * len(paths), strict=True):
        assert row["case"].endswith(f"tolerance {tolerance_mm:g} mm")
        assert row["frames"] == theirs["frames"]
        _positive(row, "keys", "seconds", "frames_per_second", "solver_ms_per_frame",
                  "iterations_per_frame", "ratio_to_blender_bake", "hand_distance_mm")
        assert row["unconverged_frames"] == 0
        assert row["hand_distance_max_mm"] <= tolerance_mm * 1.001  # the keys, played back
    tight, loose = ours[0], ours[len(paths)]
    assert loose["iterations_per_frame"] < tight["iterations_per_frame"]
