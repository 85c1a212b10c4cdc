"""Periodic tasks (paper Fig. 9): drift in joint space over many cycles, coupled8 against
uncoupled8.

Both hands follow a vertical figure-eight (low priority), the four foot sites stay on the
ground (high), the centre of mass stays between the feet (highest)
(:func:`solver.body.scenarios.periodic`).  Each cycle is ``frames`` frames; at each frame the goals
move to the next phase and the solver takes at most ``iterations`` iterations, warm-started
from the previous frame and never reset, as an animator's rig would be (Klein & Huang 1983:
a cyclic task does not give a cyclic joint motion).

Before cycle 1 the solver converges at phase 0 from the rest pose (``WARMUP`` iterations), so
that cycle 1 is a proper reference.  The drift of cycle ``k`` is the distance between its
frames and the frames of cycle 1 at the same phase, averaged over the frames of the cycle:

- ``spine_dofs``: Euclidean norm over the vertebrae's dofs (radians);
- ``all_dofs``: over every dof (the root's translation, metres, included);
- ``spine_bones``: sum over the vertebrae of the angle of the rotation between the two poses
  of each bone's local rotation (radians; the same bones in both models, so comparable);
- ``all_bones``: the same sum over every rotating bone (root orientation included).
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from experiments import metrics as mt
from solver.body.models import build_model
from solver.body.scenarios import HIGH
from solver.body.scenarios import periodic as periodic_scenario
from solver.constraints import compile_rows

MODELS = ("coupled8", "uncoupled8")
CYCLES = 2000
FRAMES = 30
ITERATIONS = 3
WARMUP = 300
TOLERANCE = 1e-6
CHECKPOINTS = (1, 10, 100, 1000, 2000)
MEASURES = ("spine_dofs", "all_dofs", "spine_bones", "all_bones")


def drift_row(dq: np.ndarray, angles: np.ndarray, spine_mask: np.ndarray,
              spine_index: np.ndarray) -> tuple[float, float, float, float]:
    """One frame's drift in each of :data:`MEASURES`, from its joint-space distance ``dq`` and
    each bone's rotation angle ``angles`` to the same phase of the reference cycle."""
    return (float(np.linalg.norm(dq[spine_mask])), float(np.linalg.norm(dq)),
            float(angles[spine_index].sum()), float(angles.sum()))


def checkpoints(cycles: int) -> list[int]:
    """The cycles whose postures are kept: :data:`CHECKPOINTS` up to ``cycles``, and the
    last one."""
    out = [c for c in CHECKPOINTS if c <= cycles]
    return out if cycles in out else [*out, cycles]


def simulate(
    name: str,
    cycles: int = CYCLES,
    frames: int = FRAMES,
    iterations: int = ITERATIONS,
    progress: bool = True,
    method: str | None = None,
) -> dict:
    """Run the periodic scenario with spine ``name``; plain arrays and numbers (picklable).
    ``method``: the solver's inequality method (None: its default)."""
    if cycles < 1 or frames < 2 or iterations < 1:
        raise ValueError("need cycles >= 1, frames >= 2 and iterations >= 1")
    start = time.perf_counter()
    model = build_model(name, body="full")
    sk = model.skeleton
    scenario = periodic_scenario(model, **mt.method_options(method))
    solver = scenario.solver
    scenario.set_phase(0.0)
    warm = solver.solve(scenario.q0, max_iterations=WARMUP, tolerance=TOLERANCE)
    q = warm.q
    spine_mask = mt.spine_dofs(model)
    bones = mt.rotating_bones(sk)
    spine_index = [bones.index(b) for b in mt.spine_bones(model)]
    C, b, _ = compile_rows(sk, model.equalities) if model.equalities else (None, None, None)
    U, u, _ = compile_rows(sk, model.inequalities) if model.inequalities else (None, None, None)
    levels = mt.level_names(sorted(warm.errors, reverse=True))
    keep = set(checkpoints(cycles))

    ref_q = np.empty((frames, sk.n_dofs))
    ref_R = np.empty((frames, len(bones), 3, 3))
    drift = {m: np.zeros(cycles) for m in MEASURES}
    drift_max = {m: np.zeros(cycles) for m in MEASURES}
    worst = dict.fromkeys(levels.values(), 0.0)
    error_sum = dict.fromkeys(levels.values(), 0.0)
    eq_max = ineq_max = 0.0
    torsion_frames = curvature_frames = torsion_max = 0
    lost_frames = 0  # frames ending with the highest or high level off by more than 1 cm
    largest_step = 0.0
    iteration_seconds: list[float] = []
    postures: dict[int, np.ndarray] = {}
    goals: dict[int, list[np.ndarray]] = {}
    every = max(1, cycles // 20)
    for c in range(cycles):
        per_frame = np.zeros((len(MEASURES), frames))
        for f in range(frames):
            scenario.set_phase(((f + 1) / frames) % 1.0)
            result = solver.solve(q, max_iterations=iterations, tolerance=TOLERANCE)
            q = result.q
            iteration_seconds.extend(r.seconds for r in result.iterations)
            largest_step = max([largest_step, *(r.step_norm for r in result.iterations)])
            lost_frames += any(e > 1e-2 for p, e in result.errors.items() if p >= HIGH)
            for p, e in result.errors.items():
                worst[levels[p]] = max(worst[levels[p]], e)
                error_sum[levels[p]] += e
            if C is not None:
                eq_max = max(eq_max, float(np.max(np.abs(C @ q - b))))
            if U is not None:
                ineq_max = max(ineq_max, float(np.max(U @ q - u)))
            rotations = sk.bone_rotations(q)
            R = np.array([rotations[bone] for bone in bones])
            angles = mt.spine_angles(model, q, rotations)
            regions = mt.bone_regions(model)
            tors = mt.sign_changes(angles[:, 2], regions)["inside"]
            curv = max(mt.sign_changes(angles[:, k], regions)["inside"] for k in (0, 1))
            torsion_frames += tors > 0
            torsion_max = max(torsion_max, tors)
            curvature_frames += curv > 0
            if c == 0:
                ref_q[f], ref_R[f] = q, R
                continue
            per_frame[:, f] = drift_row(q - ref_q[f], mt.rotation_angles(R, ref_R[f]),
                                        spine_mask, spine_index)
        for k, m in enumerate(MEASURES):
            drift[m][c] = per_frame[k].mean()
            drift_max[m][c] = per_frame[k].max()
        if c + 1 in keep:
            postures[c + 1] = q.copy()
            goals[c + 1] = [solver.task(h).goal.copy() for h in ("l_hand", "r_hand")]
        if progress and ((c + 1) % every == 0 or c + 1 == cycles):
            elapsed = time.perf_counter() - start
            eta = elapsed / (c + 1) * (cycles - c - 1)
            print(
                f"[periodic] {name}: cycle {c + 1}/{cycles}, {elapsed:.0f} s (eta {eta:.0f} s),"
                f" drift spine {drift['spine_dofs'][c]:.3f} rad,"
                f" spine bones {drift['spine_bones'][c]:.3f} rad",
                flush=True,
            )
    n_frames = cycles * frames
    return {
        "name": name,
        "warmup": {
            "iterations": len(warm.iterations),
            "errors": {levels[p]: float(e) for p, e in warm.errors.items()},
        },
        "seconds": time.perf_counter() - start,
        "iterations": len(iteration_seconds),
        "median_seconds_per_iteration": float(np.median(iteration_seconds)),
        "worst_errors": worst,
        "mean_errors": {k: v / n_frames for k, v in error_sum.items()},
        "largest_step_norm": largest_step,
        "frames_with_high_levels_lost": int(lost_frames),
        "equality_residual_max": eq_max,
        "inequality_excess_max": ineq_max,
        "frames": n_frames,
        "frames_with_torsion_change_inside": int(torsion_frames),
        "torsion_changes_inside_max": int(torsion_max),
        "frames_with_curvature_change_inside": int(curvature_frames),
        "drift": drift,
        "drift_max": drift_max,
        "postures": postures,
        "goals": goals,
        "q0": warm.q,
    }


def run(
    out: Path,
    *,
    cycles: int = CYCLES,
    frames: int = FRAMES,
    iterations: int = ITERATIONS,
    jobs: int = 2,
    figures: bool = True,
    progress: bool = True,
    method: str | None = None,
) -> dict:
    """Simulate both models (in ``jobs`` processes), write the figures, return the metrics."""
    args = [(name, cycles, frames, iterations, progress, method) for name in MODELS]
    if jobs > 1:
        with ProcessPoolExecutor(min(jobs, len(MODELS)), mp_context=get_context("spawn")) as ex:
            sims = list(ex.map(simulate, *zip(*args, strict=True)))
    else:
        sims = [simulate(*a) for a in args]
    by_name = {s["name"]: s for s in sims}
    marks = checkpoints(cycles)
    metrics: dict = {
        "settings": {
            "cycles": cycles,
            "frames_per_cycle": frames,
            "iterations_per_frame": iterations,
            "warmup_iterations": WARMUP,
            "tolerance": TOLERANCE,
            "threshold_rad": mt.THRESHOLD,
            "damping": periodic_scenario(build_model(MODELS[0], body="full")).solver.damping,
            "inequality_method": periodic_scenario(
                build_model(MODELS[0], body="full"), **mt.method_options(method)
            ).solver.inequality_method,
            "checkpoints": marks,
        }
    }
    for name, s in by_name.items():
        metrics[name] = {
            key: s[key]
            for key in (
                "seconds",
                "iterations",
                "median_seconds_per_iteration",
                "warmup",
                "worst_errors",
                "mean_errors",
                "largest_step_norm",
                "frames_with_high_levels_lost",
                "equality_residual_max",
                "inequality_excess_max",
                "frames",
                "frames_with_torsion_change_inside",
                "torsion_changes_inside_max",
                "frames_with_curvature_change_inside",
            )
        }
        metrics[name]["drift_at"] = {
            str(c): {m: float(s["drift"][m][c - 1]) for m in MEASURES} for c in marks
        }
        metrics[name]["drift_max_at"] = {
            str(c): {m: float(s["drift_max"][m][c - 1]) for m in MEASURES} for c in marks
        }
        tail = max(1, cycles // 10)
        metrics[name]["drift_last_tenth_mean"] = {
            m: float(np.mean(s["drift"][m][-tail:])) for m in MEASURES
        }
        metrics[name]["drift"] = {m: [float(f"{v:.6g}") for v in s["drift"][m]] for m in MEASURES}
    c, u = (metrics[n]["drift_last_tenth_mean"] for n in MODELS)
    metrics["ratio_coupled_to_uncoupled_last_tenth"] = {
        m: (c[m] / u[m] if u[m] > 0 else None) for m in MEASURES
    }
    if figures:
        _figures(out, by_name, marks)
    return metrics


def _figures(out: Path, sims: dict, marks: list[int]) -> None:
    from experiments import figures as plots

    grid = []
    for name in ("uncoupled8", "coupled8"):
        model = build_model(name, body="full")
        s = sims[name]
        for view in ("front", "side"):
            grid.append(
                [
                    (
                        f"{name}\nafter {c} cycle{'s' if c > 1 else ''}",
                        model,
                        s["postures"][c],
                        s["goals"][c],
                        view,
                    )
                    for c in marks
                ]
            )
    plots.posture_grid(
        out / "periodic_postures.png",
        grid,
        "Periodic figure-eight: postures at phase 0 after increasing cycle counts (stars: hands)",
    )
    plots.drift(
        out / "periodic_drift.png",
        {name: {m: sims[name]["drift"][m] for m in MEASURES} for name in MODELS},
        "Drift per cycle: distance to cycle 1 at the same phase (mean over the cycle's frames)",
    )
