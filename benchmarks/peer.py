"""Peer benchmark: our prioritized solver and mink (MuJoCo + a QP per step) on one humanoid.

    python -m benchmarks.peer [--json] [--repeats 7] [--steps 300] [--models coupled8 ...]

Needs ``requirements/peer.txt`` (mink, mujoco, daqp), in its own venv: ``tools/dev.sh peer``.

Per spine model, in one run:

1. the same humanoid exported to MJCF (:mod:`benchmarks.mjcf`: swing joints as balls whose twist
   is held at zero) and checked against our forward kinematics at random configurations
   within the limits, every site within :data:`AGREEMENT` m before anything is timed; the
   same check on two hinges per swing shows why they were not used;
2. the paper's balance set-up (:func:`solver.body.scenarios.balance`) in both: ours as strict
   levels, mink's as weighted tasks, one cost per level (:data:`WEIGHTINGS`; mink's cost
   multiplies the residual, so the QP weighs its square), each without and with mink's
   per-task damping (:data:`LM_DAMPINGS`), and the middle goals as the paper's or farther
   (:data:`REACHES`).  The coupling equalities are hard
   in both: MJCF joint equalities (mink's ``EqualityConstraintTask`` as a constraint) where
   pairwise, the rest and the swings' zero twist as linear constraints on our coordinates
   through :meth:`benchmarks.mjcf.MjcfModel.tangent_map`; per-component limits of ball and swing
   joints and the coupling inequalities as a mink limit the same way, hinge ranges by mink's
   ``ConfigurationLimit``;
3. the median time of one IK step (ours one iteration of ``Solver.solve``, on the numpy path
   and, where it loads, on the compiled kernel; mink's ``solve_ik`` plus
   ``integrate_inplace``), steps until a step is shorter than
   :data:`MIN_STEP` (at most ``--steps``), and each task's error at the end, measured by our
   tasks on the final configuration: what the weights cost the high-priority goals (CoM,
   feet) where the lower ones (hands, right foot, head) cannot all be met (reach 2; at the
   paper's reach 1 mink meets them all);
4. time to solution (:func:`bench_solutions`): ours and mink (:data:`SOLUTION_WEIGHTING`) from
   rest on the paper's goals and on the goal sets reachable by construction
   (:mod:`benchmarks.reachable`), each met when every level is within
   :data:`benchmarks.reachable.TOLERANCE` by our tasks: the share met within
   :data:`SOLUTION_STEPS`, the median iterations (ours) or steps (mink) and CPU seconds to
   get there, and the largest limit or coupling violation of the poses met.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import statistics
import time
from dataclasses import dataclass

# One BLAS thread for both solvers (set before numpy loads): on the shared 2-core machine
# OpenBLAS's second thread made mink's QP Hessian W^T W (117 dofs) 30x slower, measured
# (7.6 against 0.25 ms), and its whole step 5x.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import mink
import mujoco
import numpy as np

from benchmarks import reachable
from benchmarks.measure import table
from benchmarks.mjcf import MjcfModel, export
from solver import ComTask, OrientationTask, PositionTask, Solver, kernel
from solver.body.models import Model, build_model
from solver.body.scenarios import HIGH, HIGHEST, LOW, MIDDLE, balance_solver
from solver.constraints import compile_rows
from solver.skeleton import JointType

MODELS = ("coupled8", "uncoupled8", "coupled24", "uncoupled24")
#: mink task cost per priority level, by weighting name.
WEIGHTINGS: dict[str, dict[int, float]] = {
    "1e4/1e2/1/1e-2": {HIGHEST: 1e4, HIGH: 1e2, MIDDLE: 1.0, LOW: 1e-2},
    "1e2/1e1/1/1e-1": {HIGHEST: 1e2, HIGH: 1e1, MIDDLE: 1.0, LOW: 1e-1},
}
AGREEMENT = 1e-9  # m, at every site
MIN_STEP = 1e-6  # rad or m: a (mink) step shorter than this has converged
OUR_TOLERANCE = 1e-9  # m or rad: every level within this, our solve has converged
#: The middle goals' distance from their start, times the paper's: 1 is the paper's set-up,
#: 2 puts the hands and the right foot out of reach, against the centre of mass and the feet.
REACHES = (1.0, 2.0)
QP_SOLVER = "daqp"
#: mink's damping on every dof, added to the QP's Hessian (its default is 1e-12).
MINK_DAMPING = 1e-3
#: mink's per-task Levenberg-Marquardt damping (``lm_damping``, scaled by the task's weighted
#: squared error): 0 is mink's default, 1 what its docs suggest for out-of-reach targets.
LM_DAMPINGS = (0.0, 1.0)
LIMIT_GAIN = 0.95  # as mink's ConfigurationLimit
#: mink's weighting in the time to solution: the one that meets the most reachable goals.
SOLUTION_WEIGHTING = "1e2/1e1/1/1e-1"
SOLUTION_STEPS = 100  # most iterations (ours) or steps (mink) to a solution


class Coordinates:
    """Our configuration and the map from mink's tangent space onto it, cached per ``qpos``."""

    def __init__(self, exported: MjcfModel):
        self.exported = exported
        self._qpos: np.ndarray | None = None

    def at(self, configuration: mink.Configuration) -> tuple[np.ndarray, np.ndarray, tuple]:
        """``(q, M, (twists, T))`` at the configuration's ``qpos``."""
        qpos = configuration.q
        if self._qpos is None or not np.array_equal(qpos, self._qpos):
            self._qpos = qpos.copy()
            q, M, twists, T = self.exported.state(qpos)
            self._value = (q, M, (twists, T))
        return self._value


class OurEqualities(mink.Task):
    """The coupling equalities MJCF cannot hold and every ball swing's zero twist, as one
    task for mink's ``constraints`` (met exactly, to first order, at every step)."""

    def __init__(self, coordinates: Coordinates):
        super().__init__(cost=np.ones(1))
        self.coordinates = coordinates
        sk = coordinates.exported.skeleton
        others = coordinates.exported.other_equalities
        self.E, self.e, _ = compile_rows(sk, others)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        q, _, (twists, _) = self.coordinates.at(configuration)
        return np.concatenate((self.E @ q - self.e, twists))

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        _, M, (_, T) = self.coordinates.at(configuration)
        return np.vstack((self.E @ M, T))


class OurLimits(mink.Limit):
    """Per-component limits of ball and swing joints (on the exponential map, as ours) and
    the coupling inequalities, linearised through the tangent map like mink's own limits."""

    def __init__(self, coordinates: Coordinates, inequalities, gain: float = LIMIT_GAIN):
        self.coordinates = coordinates
        self.gain = gain
        sk = coordinates.exported.skeleton
        quaternion = {JointType.BALL, JointType.SWING}
        moving = np.array([sk.joints[j].type in quaternion for j in sk.dof_joint])
        self.upper_dofs = np.flatnonzero(moving & np.isfinite(sk.upper))
        self.lower_dofs = np.flatnonzero(moving & np.isfinite(sk.lower))
        self.upper = sk.upper[self.upper_dofs]
        self.lower = sk.lower[self.lower_dofs]
        self.G, self.h, _ = compile_rows(sk, inequalities)

    def compute_qp_inequalities(
        self, configuration: mink.Configuration, dt: float
    ) -> mink.limits.limit.Constraint:
        del dt  # a position limit, as mink's
        q, M, _ = self.coordinates.at(configuration)
        g = self.gain
        G = np.vstack((M[self.upper_dofs], -M[self.lower_dofs], self.G @ M))
        h = np.concatenate(
            (g * (self.upper - q[self.upper_dofs]), g * (q[self.lower_dofs] - self.lower)),
        )
        h = np.concatenate((h, g * (self.h - self.G @ q)))
        return mink.limits.limit.Constraint(G=G, h=h)


@dataclass
class Peer:
    """Our balance problem as mink sees it."""

    model: Model
    solver: Solver
    exported: MjcfModel
    mj: mujoco.MjModel
    configuration: mink.Configuration
    tasks: list
    limits: list
    constraints: list
    damping: float
    coordinates: Coordinates

    def reset(self, q: np.ndarray) -> None:
        self.configuration.update(self.exported.qpos(q))

    def step(self) -> float:
        """One mink IK step (``solve_ik`` then ``integrate_inplace``); its tangent norm."""
        v = mink.solve_ik(
            self.configuration,
            self.tasks,
            1.0,
            QP_SOLVER,
            damping=self.damping,
            limits=self.limits,
            constraints=self.constraints,
        )
        self.configuration.integrate_inplace(v, 1.0)
        return float(np.linalg.norm(v))

    def q(self) -> np.ndarray:
        return self.exported.q(self.configuration.q)


def _task_sites(solver: Solver) -> dict[str, tuple[str, tuple[float, ...]]]:
    return {
        f"task:{t.name}": (t.effector, tuple(t.point))
        for t in solver.tasks
        if isinstance(t, PositionTask)
    }


def balance_problem(model: Model, reach: float = 1.0) -> tuple[Solver, np.ndarray]:
    """The balance scenario, its middle-priority goals (hands, right toes) moved ``reach``
    times as far from where they start (1: the paper's set-up)."""
    solver, q0 = balance_solver(model)
    kin = model.skeleton.forward(q0)
    for t in solver.tasks:
        if t.priority == MIDDLE and isinstance(t, PositionTask):
            start = kin.point(model.skeleton.index[t.effector], t.point)
            solver.set_goal(t.name, start + reach * (t.goal - start))
    return solver, q0


def build_peer(
    model: Model,
    solver: Solver,
    q0: np.ndarray,
    costs: dict[int, float],
    lm_damping: float = 0.0,
    damping: float = MINK_DAMPING,
) -> Peer:
    """``solver``'s tasks, limits and coupling as mink tasks, limits and constraints on the
    exported ``model``, with ``costs`` per priority level and ``lm_damping`` on every task,
    starting at ``q0``."""
    coupled = model.spine.startswith("coupled")
    equalities = model.equalities if coupled else ()
    inequalities = model.inequalities if coupled else ()
    sites = {**model.sites, **_task_sites(solver)}
    exported = export(model.skeleton, sites, equalities, model.name)
    mj = mujoco.MjModel.from_xml_string(exported.xml)
    configuration = mink.Configuration(mj, exported.qpos(q0))
    com0 = model.skeleton.forward(q0).com()
    tasks: list = []
    for t in solver.tasks:
        w = costs[t.priority] * np.sqrt(t.weight)
        if isinstance(t, ComTask):
            cost = np.zeros(3)
            cost[list(t.axes)] = w
            task = mink.ComTask(cost=cost, lm_damping=lm_damping)
            target = com0.copy()
            target[list(t.axes)] = t.goal[list(t.axes)]
            task.set_target(target)
        elif isinstance(t, PositionTask):
            task = mink.FrameTask(
                f"task:{t.name}",
                "site",
                position_cost=w,
                orientation_cost=0.0,
                lm_damping=lm_damping,
            )
            task.set_target(mink.SE3.from_translation(t.goal))
        elif isinstance(t, OrientationTask):
            task = mink.FrameTask(
                t.effector, "body", position_cost=0.0, orientation_cost=w, lm_damping=lm_damping
            )
            task.set_target(mink.SE3.from_rotation(mink.SO3.from_matrix(t.goal)))
        else:
            raise TypeError(f"task {t.name!r}: no mink counterpart for {type(t).__name__}")
        tasks.append(task)
    coordinates = Coordinates(exported)
    limits = [mink.ConfigurationLimit(mj, gain=LIMIT_GAIN), OurLimits(coordinates, inequalities)]
    constraints: list = [OurEqualities(coordinates)]
    if mj.neq:
        constraints.append(mink.EqualityConstraintTask(mj, cost=1.0))
    return Peer(
        model, solver, exported, mj, configuration, tasks, limits, constraints, damping, coordinates
    )


# -- agreement -------------------------------------------------------------------------------


def random_configurations(model: Model, count: int, seed: int = 0) -> np.ndarray:
    """Configurations within the limits (open sides within +-0.5 rad or m of rest)."""
    sk = model.skeleton
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(sk.lower), sk.lower, -0.5)
    hi = np.where(np.isfinite(sk.upper), sk.upper, 0.5)
    return rng.uniform(lo, hi, size=(count, sk.n_dofs))


def site_errors(model: Model, swing: str, configurations: np.ndarray) -> dict:
    """Largest distance between our and MuJoCo's sites, and centres of mass, over the
    configurations, on the MJCF with ``swing`` joints as given."""
    exported = export(model.skeleton, model.sites, (), model.name, swing=swing)
    mj = mujoco.MjModel.from_xml_string(exported.xml)
    data = mujoco.MjData(mj)
    sk = model.skeleton
    ids = {s: mj.site(s).id for s in model.sites}
    worst_site, worst_com = 0.0, 0.0
    for q in configurations:
        data.qpos[:] = exported.qpos(q)
        mujoco.mj_kinematics(mj, data)
        mujoco.mj_comPos(mj, data)
        kin = sk.forward(q)
        for site, (joint, point) in model.sites.items():
            ours = kin.point(sk.index[joint], np.asarray(point, dtype=float))
            worst_site = max(worst_site, float(np.linalg.norm(ours - data.site_xpos[ids[site]])))
        worst_com = max(worst_com, float(np.linalg.norm(kin.com() - data.subtree_com[1])))
    return {"site_m": worst_site, "com_m": worst_com}


# -- measuring -------------------------------------------------------------------------------


def task_errors(solver: Solver, q: np.ndarray) -> dict[str, float]:
    """Each task's error norm at ``q`` (m or rad), by our tasks."""
    kin = solver.skeleton.forward(q)
    return {t.name: float(np.linalg.norm(t.evaluate(kin)[0])) for t in solver.tasks}


def constraint_residuals(model: Model, q: np.ndarray) -> dict[str, float]:
    """Largest coupling-equality residual and largest violation of a limit or coupling
    inequality at ``q`` (0 when every one holds)."""
    sk = model.skeleton
    coupled = model.spine.startswith("coupled")
    worst_eq, worst_ineq = 0.0, float(max(0.0, np.max(q - sk.upper), np.max(sk.lower - q)))
    if coupled and model.equalities:
        E, e, _ = compile_rows(sk, model.equalities)
        worst_eq = float(np.max(np.abs(E @ q - e)))
    if coupled and model.inequalities:
        G, h, _ = compile_rows(sk, model.inequalities)
        worst_ineq = max(worst_ineq, float(np.max(G @ q - h)))
    return {"equality": worst_eq, "violation": worst_ineq}


def time_mink_run(peer: Peer, q0: np.ndarray, steps: int) -> float:
    """Seconds per mink step over one run of ``steps`` steps from ``q0``."""
    peer.reset(q0)
    start = time.perf_counter()
    for _ in range(steps):
        peer.step()
    return (time.perf_counter() - start) / steps


def time_our_run(solver: Solver, q0: np.ndarray, steps: int) -> float:
    """Seconds per iteration of our solver over one solve of ``steps`` iterations."""
    start = time.perf_counter()
    result = solver.solve(q0, max_iterations=steps, tolerance=0.0)
    return (time.perf_counter() - start) / max(len(result.iterations), 1)


def converge_mink(peer: Peer, q0: np.ndarray, max_steps: int) -> tuple[np.ndarray, int, float]:
    """Steps from ``q0`` until one is shorter than :data:`MIN_STEP` (or ``max_steps``): the
    configuration, the steps taken and the last step's length."""
    peer.reset(q0)
    taken, length = 0, float("inf")
    while taken < max_steps and length >= MIN_STEP:
        length = peer.step()
        taken += 1
    return peer.q(), taken, length


def _level_errors(errors: dict[str, float], solver: Solver, priority: int) -> float:
    return float(np.sqrt(sum(errors[t.name] ** 2 for t in solver.tasks if t.priority == priority)))


def _summary(
    name: str, ms: float, steps: int, last: float, errors: dict, residuals: dict, solver
) -> dict:
    return {
        "solver": name,
        "ms_per_step": ms,
        "steps": steps,
        "last_step": last,
        "com_m": errors["balance"],
        "feet_m": _level_errors(errors, solver, HIGH),
        "reach_m": _level_errors(errors, solver, MIDDLE),
        "head_rad": _level_errors(errors, solver, LOW),
        "equality_residual": residuals["equality"],
        "violation": residuals["violation"],
        "task_errors": errors,
    }


def bench_scenario(
    model: Model, reach: float, steps: int, repeats: int, timed_steps: int = 20
) -> list[dict]:
    """Ours and mink (each weighting and damping) on the balance set-up with ``reach``.

    The timed runs of all solvers alternate, so that a change in the machine's load falls on
    each of them alike; each figure is the median of ``repeats`` runs of ``timed_steps``."""
    solver, q0 = balance_problem(model, reach)
    solver.kernel = "numpy"  # ours on numpy; on the compiled kernel below, where it loads
    peers = {
        f"mink {label} lm={lm:g}": build_peer(model, solver, q0, costs, lm)
        for label, costs in WEIGHTINGS.items()
        for lm in LM_DAMPINGS
    }
    ours = "ours (strict levels)"
    # Ours again on the compiled kernel, where it loads (the same solver, its own instance).
    compiled = f"ours ({kernel.status()})" if kernel.available() else None
    kernel_solver = balance_problem(model, reach)[0] if compiled else None
    runs: dict[str, list[float]] = {ours: [], **({compiled: []} if compiled else {}),
                                    **{name: [] for name in peers}}
    time_our_run(solver, q0, 2)  # warm caches
    if kernel_solver is not None:
        time_our_run(kernel_solver, q0, 2)
    for peer in peers.values():
        time_mink_run(peer, q0, 2)
    for _ in range(repeats):
        runs[ours].append(time_our_run(solver, q0, timed_steps))
        if kernel_solver is not None:
            runs[compiled].append(time_our_run(kernel_solver, q0, timed_steps))
        for name, peer in peers.items():
            runs[name].append(time_mink_run(peer, q0, timed_steps))
    ms = {name: statistics.median(times) * 1e3 for name, times in runs.items()}
    # Ours stops by its own rules (every level within OUR_TOLERANCE, or a step that vanished):
    # its line search can take one very short step and move on, which is not convergence.
    result = solver.solve(q0, max_iterations=steps, tolerance=OUR_TOLERANCE)
    finals = {ours: (result.q, len(result.iterations), result.iterations[-1].step_norm)}
    if kernel_solver is not None:
        on_kernel = kernel_solver.solve(q0, max_iterations=steps, tolerance=OUR_TOLERANCE)
        finals[compiled] = (on_kernel.q, len(on_kernel.iterations),
                            on_kernel.iterations[-1].step_norm)
    finals.update({name: converge_mink(peer, q0, steps) for name, peer in peers.items()})
    rows = [
        _summary(
            name,
            ms[name],
            count,
            last,
            task_errors(solver, q),
            constraint_residuals(model, q),
            solver,
        )
        for name, (q, count, last) in finals.items()
    ]
    for r in rows:
        r["ratio_to_ours"] = r["ms_per_step"] / ms[ours]
    return rows


def _levels_met(solver: Solver, q: np.ndarray) -> bool:
    """Every level within :data:`benchmarks.reachable.TOLERANCE` at ``q`` (our tasks)."""
    return all(e <= reachable.TOLERANCE for e in solver.evaluate(q).values())


def mink_to_solution(peer: Peer, solver: Solver, q0: np.ndarray, steps: int) -> dict:
    """mink's steps from ``q0`` until every level is met (or ``steps``): met, the steps, the
    CPU seconds of the steps (the check between them not counted) and the end pose."""
    peer.reset(q0)
    seconds, taken = 0.0, 0
    met = _levels_met(solver, peer.q())
    while not met and taken < steps:
        start = time.process_time()
        peer.step()
        seconds += time.process_time() - start
        taken += 1
        met = _levels_met(solver, peer.q())
    return {"met": met, "steps": taken, "cpu_s": seconds, "q": peer.q()}


def ours_to_solution(solver: Solver, q0: np.ndarray, steps: int) -> dict:
    """Our solve from ``q0`` to :data:`benchmarks.reachable.TOLERANCE` (at most ``steps``
    iterations): met, the iterations, the CPU seconds and the end pose."""
    start = time.process_time()
    result = solver.solve(q0, max_iterations=steps, tolerance=reachable.TOLERANCE)
    seconds = time.process_time() - start
    return {"met": bool(result.converged), "steps": len(result.iterations), "cpu_s": seconds,
            "q": result.q}


def _solution_row(name: str, solver_name: str, model: Model, runs: list[dict]) -> dict:
    met = [r for r in runs if r["met"]]
    worst = max((reachable.held(model, r["q"])["violation"] for r in met), default=0.0)
    return {
        "goals": name,
        "solver": solver_name,
        "sets": len(runs),
        "met": len(met),
        "share_met": len(met) / len(runs),
        "median_steps": float(statistics.median(r["steps"] for r in met)) if met else None,
        "median_cpu_ms": statistics.median(r["cpu_s"] for r in met) * 1e3 if met else None,
        "violation": worst,
    }


def bench_solutions(model: Model, sets: int, steps: int = SOLUTION_STEPS) -> list[dict]:
    """Ours and mink from rest to every level met: the paper's goals and ``sets`` goal sets
    reachable by construction (:func:`benchmarks.reachable.goal_configurations`)."""
    costs = WEIGHTINGS[SOLUTION_WEIGHTING]
    ours, theirs = "ours (strict levels)", f"mink {SOLUTION_WEIGHTING} lm=0"
    rows = []
    problems = [("paper", [None])]
    if sets:
        targets = reachable.goal_configurations(model, sets, reachable.SEEDS[model.spine])
        problems.append(("reachable", targets))
    for name, targets in problems:
        runs: dict[str, list[dict]] = {ours: [], theirs: []}
        for target in targets:
            solver, q0 = balance_problem(model)
            if target is not None:
                reachable.balance_goals(model, solver, target)
            runs[ours].append(ours_to_solution(solver, q0, steps))
            peer = build_peer(model, solver, q0, costs)
            runs[theirs].append(mink_to_solution(peer, solver, q0, steps))
        rows += [_solution_row(name, who, model, r) for who, r in runs.items()]
    return rows


def bench_model(spine: str, steps: int, repeats: int, reaches: tuple[float, ...],
                sets: int = reachable.SETS) -> dict:
    """Agreement, then ours and mink on ``spine``'s full humanoid, per reach."""
    model = build_model(spine, "full")
    configurations = random_configurations(model, 20)
    agreement = {swing: site_errors(model, swing, configurations) for swing in ("ball", "hinges")}
    if agreement["ball"]["site_m"] > AGREEMENT or agreement["ball"]["com_m"] > AGREEMENT:
        raise RuntimeError(f"{spine}: MJCF and our kinematics disagree: {agreement['ball']}")
    exported = export(model.skeleton, model.sites, model.equalities, model.name)
    return {
        "model": spine,
        "dofs": model.skeleton.n_dofs,
        "mujoco_nv": exported.nv,
        "mjcf_joint_equalities": len(exported.joint_equalities),
        "other_equalities": len(exported.other_equalities),
        "agreement": agreement,
        "scenarios": [
            {"reach": reach, "rows": bench_scenario(model, reach, steps, repeats)}
            for reach in reaches
        ],
        "solutions": bench_solutions(model, sets),
    }


def _display(rows: list[dict]) -> list[dict]:
    """Rows with floats in 3 significant digits (errors span 1e-15 to 1 m)."""
    return [{k: f"{v:.3g}" if isinstance(v, float) else v for k, v in r.items()} for r in rows]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.peer", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of tables")
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per case (median)")
    parser.add_argument("--steps", type=int, default=300, help="most steps to converge")
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    parser.add_argument(
        "--reaches",
        nargs="+",
        type=float,
        default=list(REACHES),
        help="middle goals' distance from start, times the paper's",
    )
    parser.add_argument("--sets", type=int, default=reachable.SETS,
                        help="reachable goal sets per body in the time to solution")
    args = parser.parse_args(argv)
    report = {
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "mujoco": mujoco.__version__,
            "mink": importlib.metadata.version("mink"),
            "daqp": importlib.metadata.version("daqp"),
            "qp_solver": QP_SOLVER,
            "processor": platform.machine(),
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "load_average": os.getloadavg()[0],
        },
        "min_step": MIN_STEP,
        "mink_damping": MINK_DAMPING,
        "models": [
            bench_model(m, args.steps, args.repeats, tuple(args.reaches), args.sets)
            for m in args.models
        ],
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    machine = report["machine"]
    print(
        f"python {machine['python']}, numpy {machine['numpy']}, mujoco {machine['mujoco']}, "
        f"mink {machine['mink']}, QP {machine['qp_solver']} {machine['daqp']}"
    )
    for entry in report["models"]:
        ball, hinges = entry["agreement"]["ball"], entry["agreement"]["hinges"]
        print(
            f"\n{entry['model']}: {entry['dofs']} dofs (MuJoCo nv {entry['mujoco_nv']}, "
            f"{entry['mjcf_joint_equalities']} MJCF joint equalities, "
            f"{entry['other_equalities']} others); largest site distance to ours, swings as "
            f"balls {ball['site_m']:.1e} m, as two hinges {hinges['site_m']:.1e} m"
        )
        for scenario in entry["scenarios"]:
            print(f"balance, middle goals at {scenario['reach']:g} x the paper's reach:")
            print(
                table(
                    _display(scenario["rows"]),
                    [
                        "solver",
                        "ms_per_step",
                        "ratio_to_ours",
                        "steps",
                        "last_step",
                        "com_m",
                        "feet_m",
                        "reach_m",
                        "head_rad",
                        "equality_residual",
                        "violation",
                    ],
                )
            )
        print(f"time to solution from rest (every level within {reachable.TOLERANCE:g}, at most "
              f"{SOLUTION_STEPS} steps; CPU time):")
        print(table(_display(entry["solutions"]), ["goals", "solver", "sets", "met", "share_met",
                                                   "median_steps", "median_cpu_ms",
                                                   "violation"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
