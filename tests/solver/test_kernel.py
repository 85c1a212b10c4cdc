"""The compiled kernel against its oracle, the numpy path, and its fallback to numpy.

Parity: forward kinematics (world frames, positions, dof axes), point Jacobians and the task
errors and Jacobians, to 1e-10, over random trees, the four humanoid models and every
scenario's tasks.  Without a built kernel these tests skip, unless
``COUPLED_SPINE_REQUIRE_KERNEL=1`` (``tools/dev.sh test``) makes them fail.

Fallback: a missing binary, a failed load, a wrong ABI version, a forced numpy and a failed
self-check each give the numpy path with its reason, never an exception.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pytest
import step_cases
from conftest import random_q, random_skeleton, random_tasks, seeds
from hypothesis import given
from kernel_cases import Case, all_cases, expected, model_cases, scenario_cases

from solver import PositionTask, Solver, active_set, kernel
from solver.body.models import SPINES, build_model
from solver.body.scenarios import isolated, periodic
from solver.kernel import loader
from solver.kernel.compiled import CompiledSkeleton
from solver.levels import Level, Residuals, level_scale, stack_levels

TOLERANCE = 1e-10
KERNEL_DIR = Path(loader.__file__).parent


@pytest.fixture(scope="module")
def library(compiled_kernel):
    """The kernel's library (conftest's ``compiled_kernel``: skipped where it cannot load)."""
    return compiled_kernel.library


def worst(a: np.ndarray, b: np.ndarray) -> float:
    assert a.shape == b.shape
    return float(np.max(np.abs(a - b), initial=0.0))


def assert_parity(library, sk, q, tasks) -> None:
    compiled = CompiledSkeleton(sk, library)
    reference = sk.forward(q)
    kin = compiled.forward(q)
    assert worst(kin.rotations, reference.rotations) <= TOLERANCE
    assert worst(kin.positions, reference.positions) <= TOLERANCE
    assert worst(kin.axes, reference.axes) <= TOLERANCE
    assert worst(kin.origins, reference.origins) <= TOLERANCE
    joints = np.arange(len(sk.joints))
    points = np.random.default_rng(0).normal(scale=0.1, size=(len(joints), 3))
    x, jac = compiled.point_jacobians(kin, joints, points)
    x_ref, jac_ref = reference.position_jacobians(joints, points)
    assert worst(x, x_ref) <= TOLERANCE
    assert worst(jac, jac_ref) <= TOLERANCE
    poses = np.stack([q, q + 0.1, q - 0.2])
    rotations, positions = compiled.world_frames(poses)
    rotations_ref, positions_ref = sk.world_frames(poses)
    assert worst(rotations, rotations_ref) <= TOLERANCE
    assert worst(positions, positions_ref) <= TOLERANCE
    errors, jacobian = compiled.tasks(kin, tasks)
    _, errors_ref, jacobian_ref = expected(Case("", sk, q, tasks))
    assert worst(errors, errors_ref) <= TOLERANCE
    assert worst(jacobian, jacobian_ref) <= TOLERANCE


# -- parity ----------------------------------------------------------------------------------


@given(seed=seeds)
def test_random_trees_match_numpy(library, seed):
    rng = np.random.default_rng(seed)
    sk = random_skeleton(rng, int(rng.integers(1, 10)), free_root=bool(rng.integers(2)))
    tasks = random_tasks(rng, sk, levels=2, per_level=(1, 3))
    assert_parity(library, sk, random_q(rng, sk), tasks)


@pytest.mark.parametrize("regime", ["tiny", "small", "normal", "near_pi"])
def test_every_angle_regime_matches_numpy(library, regime):
    for seed in range(10):
        rng = np.random.default_rng(seed)
        sk = random_skeleton(rng, 8, free_root=True)
        tasks = random_tasks(rng, sk, levels=2, per_level=(1, 3))
        assert_parity(library, sk, random_q(rng, sk, regime), tasks)


@pytest.mark.parametrize("case", list(model_cases()), ids=lambda case: case.name)
def test_humanoid_models_match_numpy(library, case):
    assert_parity(library, case.skeleton, case.q, case.tasks)


@pytest.mark.parametrize("case", list(scenario_cases()), ids=lambda case: case.name)
def test_scenarios_match_numpy(library, case):
    assert_parity(library, case.skeleton, case.q, case.tasks)


def assert_levels_parity(library, case: Case, rng: np.random.Generator) -> None:
    """The kernel's levels (cs_levels) against stack_levels of the numpy rows: every task's
    weight and every other task's dof mask random, each level's scale against level_scale."""
    sk, tasks = case.skeleton, list(case.tasks)
    for task in tasks:
        task.weight = float(rng.uniform(0.2, 3.0))
    masks = [rng.random(sk.n_dofs) < 0.6 if i % 2 == 0 else None for i in range(len(tasks))]
    priorities = tuple(sorted({t.priority for t in tasks}, reverse=True))
    reference = sk.forward(case.q)
    levels_ref, norms_ref, residuals_ref = stack_levels(
        tasks, masks, priorities, [t.evaluate(reference) for t in tasks], sk.n_dofs)
    compiled = CompiledSkeleton(sk, library)
    packed = compiled.pack_levels(tasks, masks, priorities)
    levels, norms, residuals = compiled.levels(compiled.forward(case.q), packed)
    assert list(norms) == list(norms_ref)
    for p in norms:
        assert abs(norms[p] - norms_ref[p]) <= TOLERANCE
    rotational = ~sk.dof_is_linear
    for level, ref, residual, residual_ref in zip(levels, levels_ref, residuals,
                                                  residuals_ref, strict=True):
        assert level.priority == ref.priority
        assert worst(level.jacobian, ref.jacobian) <= TOLERANCE
        assert worst(level.target, ref.target) <= TOLERANCE
        assert worst(residual, residual_ref) <= TOLERANCE
        assert abs(level.scale - level_scale(ref.jacobian[:, rotational])) <= TOLERANCE
    assert len(levels) == len(levels_ref)
    # The same levels from the trials' one block (forward kinematics and levels together),
    # and the kinematics made from that block when asked for.
    (levels_b, norms_b, residuals_b), block, at = compiled.evaluate(
        np.ascontiguousarray(case.q, dtype=float), packed)
    assert norms_b == norms
    # ... with each level's weighted error norm (cs_evaluate's), the line search's measure.
    assert isinstance(residuals_b, Residuals) and len(residuals_b.norms) == len(levels)
    for norm, residual_ref in zip(residuals_b.norms, residuals_ref, strict=True):
        assert abs(norm - np.sqrt(residual_ref @ residual_ref)) <= TOLERANCE
    for level, level_b, residual, residual_b in zip(levels, levels_b, residuals, residuals_b,
                                                    strict=True):
        assert level.priority == level_b.priority and level.scale == level_b.scale
        assert np.array_equal(level.jacobian, level_b.jacobian)
        assert np.array_equal(level.target, level_b.target)
        assert np.array_equal(residual, residual_b)
    kin = compiled.kinematics(block, at)
    assert worst(kin.q, np.asarray(case.q, dtype=float)) == 0.0
    assert worst(kin.rotations, reference.rotations) <= TOLERANCE
    assert worst(kin.positions, reference.positions) <= TOLERANCE
    assert worst(kin.axes, reference.axes) <= TOLERANCE
    assert worst(kin.origins, reference.origins) <= TOLERANCE


@given(seed=seeds)
def test_random_trees_levels_match_numpy(library, seed):
    rng = np.random.default_rng(seed)
    sk = random_skeleton(rng, int(rng.integers(1, 12)), free_root=bool(seed % 2))
    tasks = random_tasks(rng, sk, levels=int(rng.integers(1, 4)), per_level=(1, 3),
                         max_step=float(rng.uniform(0.01, 0.5)))
    assert_levels_parity(library, Case("random", sk, random_q(rng, sk), tasks), rng)


@pytest.mark.parametrize("case", [*model_cases(), *scenario_cases()], ids=lambda case: case.name)
def test_humanoid_and_scenario_levels_match_numpy(library, case):
    assert_levels_parity(library, case, np.random.default_rng(3))


def test_the_kinematics_are_the_numpy_type_and_feed_its_tasks(library):
    case = next(iter(model_cases()))
    kin = CompiledSkeleton(case.skeleton, library).forward(case.q)
    reference = case.skeleton.forward(case.q)
    for task in case.tasks:
        error, jacobian = task.evaluate(kin)
        error_ref, jacobian_ref = task.evaluate(reference)
        assert worst(error, error_ref) <= TOLERANCE
        assert worst(jacobian, jacobian_ref) <= TOLERANCE


def test_the_self_check_passes(library):
    from solver.kernel.check import self_check

    self_check(library)


def test_a_massless_centre_of_mass_raises_like_numpy(library):
    from solver import ComTask

    sk = random_skeleton(np.random.default_rng(3), 4, mass=False)
    compiled = CompiledSkeleton(sk, library)
    kin = compiled.forward(sk.zero())
    with pytest.raises(ValueError, match="no mass"):
        compiled.tasks(kin, [ComTask(name="com", goal=(0, 0, 0))])


def test_the_case_file_covers_every_kind_of_case():
    names = [case.name for case in all_cases()]
    assert any(name.startswith("random tree") for name in names)
    assert sum("at rest" in name for name in names) == 4
    assert any("periodic at phase" in name for name in names)


# -- ABI and fallback ------------------------------------------------------------------------


def test_the_binding_and_the_header_agree_on_the_abi_version():
    header = (KERNEL_DIR / "kernel.h").read_text()
    assert int(re.search(r"#define CS_ABI_VERSION (\d+)", header).group(1)) == loader.ABI_VERSION


def test_forced_numpy():
    loaded = loader.load(environ={"COUPLED_SPINE_KERNEL": "numpy"})
    assert not loaded.compiled
    assert loaded.description == "numpy: forced by COUPLED_SPINE_KERNEL=numpy"


def test_a_missing_binary_falls_back(tmp_path):
    loaded = loader.load(tmp_path / "coupled_spine_kernel.so", environ={})
    assert not loaded.compiled
    assert loaded.description.startswith("numpy: no compiled kernel for")
    assert "is missing" in loaded.description


def test_no_binary_for_an_unknown_platform(monkeypatch):
    monkeypatch.setattr(loader, "platform_tag", lambda: None)
    loaded = loader.load(environ={})
    assert not loaded.compiled
    assert loaded.description.startswith("numpy: no compiled kernel for")


def test_a_library_that_does_not_load_falls_back(tmp_path):
    broken = tmp_path / "coupled_spine_kernel.so"
    broken.write_bytes(b"not a shared library")
    loaded = loader.load(broken, environ={})
    assert not loaded.compiled
    assert "failed to load" in loaded.description


def test_a_wrong_abi_version_falls_back(library):
    loaded = loader.load(abi=loader.ABI_VERSION + 1, environ={})
    assert not loaded.compiled
    assert loaded.description == (f"numpy: the compiled kernel's ABI version is "
                                  f"{loader.ABI_VERSION}, this solver needs "
                                  f"{loader.ABI_VERSION + 1}")


def test_a_failed_self_check_falls_back(library):
    def mismatch(_library):
        raise AssertionError("rotations differ from numpy by 0.1")

    loaded = loader.load(check=mismatch, environ={})
    assert not loaded.compiled
    assert loaded.description == ("numpy: the compiled kernel failed its self-check "
                                  "(rotations differ from numpy by 0.1)")


def test_status_states_the_reason_once(monkeypatch, caplog):
    monkeypatch.setenv("COUPLED_SPINE_KERNEL", "numpy")
    kernel.reset()
    try:
        with caplog.at_level(logging.INFO, logger="solver.kernel"):
            assert kernel.status() == "numpy: forced by COUPLED_SPINE_KERNEL=numpy"
            assert not kernel.available()
            assert kernel.prepare(random_skeleton(np.random.default_rng(0), 3)) is None
            kernel.status()
        assert [r.getMessage() for r in caplog.records] == [
            "solver: numpy: forced by COUPLED_SPINE_KERNEL=numpy"]
    finally:
        kernel.reset()


def test_status_names_the_platform_when_compiled(library, monkeypatch):
    monkeypatch.delenv("COUPLED_SPINE_KERNEL", raising=False)
    kernel.reset()
    try:
        assert kernel.status() == f"compiled kernel ({loader.platform_tag()})"
        assert kernel.prepare(random_skeleton(np.random.default_rng(0), 3)) is not None
    finally:
        kernel.reset()


@pytest.mark.parametrize(("system", "machine", "tag"), [
    ("linux", "x86_64", "linux-x64"), ("linux", "aarch64", "linux-arm64"),
    ("win32", "AMD64", "windows-x64"), ("darwin", "arm64", "macos-arm64"),
    ("darwin", "x86_64", "macos-x64"), ("linux", "riscv64", None), ("sunos5", "x86_64", None),
])
def test_platform_tags(system, machine, tag):
    assert loader.platform_tag(system, machine) == tag


# -- the solver's setting and the kernel attached to a skeleton ------------------------------


def _balance_solver(**options):
    from solver.body.scenarios import balance

    scenario = balance(build_model("coupled8"), **options)
    return scenario.solver, scenario.q0


def test_a_solver_runs_on_the_kernel_by_default_and_numpy_when_forced(library):
    previous = kernel.reset(loader.load(environ={}))
    try:
        auto, q0 = _balance_solver()
        forced, _ = _balance_solver(kernel="numpy")
        assert auto.kernel == "auto" and forced.kernel == "numpy"
        assert auto.kernel_status == f"compiled kernel ({loader.platform_tag()})"
        assert forced.kernel_status == "numpy: forced by the solver's setting kernel='numpy'"
        assert kernel.path("numpy") == forced.kernel_status
        assert kernel.path() == auto.kernel_status
        sk = auto.skeleton
        paths = []

        def watched(*args, **kwargs):  # which path each step of a solve takes
            paths.append((active_set.compiled_step is not None, sk._compiled is not None))
            return active_set.exact_step(*args, **kwargs)

        for module in step_cases.CALLERS:
            module.exact_step = watched
        try:
            auto.solve(q0, max_iterations=3)
            on_kernel, paths[:] = list(paths), []
            forced.solve(q0, max_iterations=3)
        finally:
            for module in step_cases.CALLERS:
                module.exact_step = active_set.exact_step
        assert on_kernel and all(step and kin for step, kin in on_kernel)
        assert paths and not any(step or kin for step, kin in paths)
        assert active_set.compiled_step is None and sk._compiled is None  # (restored after)
        auto.kernel = "numpy"
        assert auto.kernel_status == forced.kernel_status
    finally:
        kernel.reset(previous)


def test_the_kinematics_a_solve_ends_with_are_numpys(library):
    """A line-search trial on the kernel keeps its kinematics as the kernel's buffer; the
    solver makes them up when asked for (a saddle check, the Newton phase's curvature): the
    same as numpy's forward kinematics there."""
    previous = kernel.reset(loader.load(environ={}))
    try:
        solver, q0 = _balance_solver()
        result = solver.solve(q0, max_iterations=3)
        assert solver._last_kinematics[1] is None  # (the last trial's: not made up yet)
        kin = solver._forward(result.q)
        reference = solver.skeleton.forward(result.q)  # (numpy: the kernel is not attached)
        assert solver.skeleton._compiled is None
        assert worst(kin.positions, reference.positions) <= TOLERANCE
        assert worst(kin.rotations, reference.rotations) <= TOLERANCE
        assert worst(kin.axes, reference.axes) <= TOLERANCE
        assert solver._forward(result.q) is kin  # (made once)
    finally:
        kernel.reset(previous)


def test_an_unknown_kernel_setting_is_refused():
    with pytest.raises(ValueError, match="kernel must be one of"):
        _balance_solver(kernel="fast")
    solver, _ = _balance_solver()
    with pytest.raises(ValueError, match="kernel must be one of"):
        solver.kernel = "compiled"
    assert solver.kernel == "auto"


def test_without_a_kernel_auto_is_numpy_with_the_reason(tmp_path, caplog):
    missing = loader.load(tmp_path / "nothing.so", environ={})
    previous = kernel.reset(missing)
    try:
        solver, q0 = _balance_solver()
        assert solver.kernel_status == missing.description
        assert solver.kernel_status.startswith("numpy: no compiled kernel")
        reference, _ = _balance_solver(kernel="numpy")
        assert np.array_equal(solver.solve(q0, max_iterations=5).q,
                              reference.solve(q0, max_iterations=5).q)
    finally:
        kernel.reset(previous)


def test_the_environment_forces_every_auto_solver_onto_numpy(monkeypatch):
    monkeypatch.setenv(loader.ENVIRONMENT, "numpy")
    previous = kernel.reset()
    try:
        solver, _ = _balance_solver()
        assert solver.kernel_status == f"numpy: forced by {loader.ENVIRONMENT}=numpy"
    finally:
        kernel.reset(previous)


@pytest.mark.parametrize("scenario", ["isolated", "periodic"])
@pytest.mark.parametrize("spine", SPINES)
def test_a_solver_on_the_kernel_solves_as_numpy_does(library, spine, scenario):
    make, body = {"isolated": (isolated, "spine"), "periodic": (periodic, "full")}[scenario]
    reference = make(build_model(spine, body), kernel="numpy")
    expected_result = reference.solver.solve(reference.q0, max_iterations=20)
    compiled = make(build_model(spine, body))
    previous = kernel.reset(loader.load(environ={}))
    try:
        assert compiled.solver.kernel_status == f"compiled kernel ({loader.platform_tag()})"
        result = compiled.solver.solve(compiled.q0, max_iterations=20)
    finally:
        kernel.reset(previous)
    assert len(result.iterations) == len(expected_result.iterations)
    assert worst(result.q, expected_result.q) <= 1e-9


def test_attach_on_the_numpy_path_changes_nothing(monkeypatch):
    monkeypatch.setenv("COUPLED_SPINE_KERNEL", "numpy")
    kernel.reset()
    try:
        sk = random_skeleton(np.random.default_rng(1), 4)
        assert not kernel.attach(sk)
        assert "kernel" not in sk.forward(sk.zero())._cache
    finally:
        kernel.reset()


def test_detach_returns_to_numpy(library):
    sk = random_skeleton(np.random.default_rng(2), 4)
    kernel.reset(loader.load(environ={}))
    try:
        assert kernel.attach(sk)
        assert "kernel" in sk.forward(sk.zero())._cache
        kernel.detach(sk)
        assert "kernel" not in sk.forward(sk.zero())._cache
    finally:
        kernel.reset()


# -- the built libraries ---------------------------------------------------------------------


def _build_tool():
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "tools" / "build_kernel.py"
    spec = importlib.util.spec_from_file_location("build_kernel", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("platform", sorted(loader.SUFFIXES))
def test_each_built_library_exports_the_kernel(platform):
    tool = _build_tool()
    path = tool.library_path(platform)
    if not path.is_file():
        pytest.skip(f"{platform}: not built (tools/dev.sh kernel)")
    assert path == loader.binary_path(platform)
    if platform.startswith("linux"):
        assert f"exports the {len(tool.EXPORTS)} cs_ functions" in tool.check_elf(platform)
    elif platform.startswith("macos"):
        assert tool.check_macos(platform).startswith(f"{platform}: exports cs_abi_version")
    else:
        assert path.read_bytes()[:2] == b"MZ"


def test_a_solver_on_the_kernel_copies_and_pickles(library):
    import copy
    import pickle

    previous = kernel.reset(loader.load(environ={}))
    try:
        solver, q0 = _balance_solver()
        expected = solver.solve(q0, max_iterations=5).q
        for other in (copy.deepcopy(solver), pickle.loads(pickle.dumps(solver))):
            assert other.kernel_status == solver.kernel_status
            assert np.array_equal(other.solve(q0, max_iterations=5).q, expected)
    finally:
        kernel.reset(previous)


def test_a_solver_copied_after_a_solve_goes_on_from_its_own_buffer(library):
    """A warm-started solve begins at the last trial's kinematics, which the solver keeps as
    the kernel's buffer and its address: a copy or a pickle of the solver (a grid's saved
    state) must go on from its own copy of that buffer, not from the original's."""
    import copy
    import pickle

    previous = kernel.reset(loader.load(environ={}))
    try:
        solver, q0 = _balance_solver()
        q = solver.solve(q0, max_iterations=5).q
        trial = solver._last_kinematics
        assert trial[0] == q.tobytes() and trial[1] is None  # the last trial's buffer kept
        copies = (copy.deepcopy(solver), pickle.loads(pickle.dumps(solver)))
        expected = solver.solve(q, max_iterations=5).q  # the original goes on
        trial[3][:] = np.nan  # then its buffer of the trial is overwritten
        for other in copies:
            assert np.array_equal(other.solve(q, max_iterations=5).q, expected)
    finally:
        kernel.reset(previous)


def test_a_copy_of_kernel_kinematics_reads_its_own_buffer(library):
    """The kernel's kinematics keep the address of their buffer: a copy (as a solver's warm
    state is copied or pickled) must read its own buffer, not the original's."""
    import copy
    import pickle

    previous = kernel.reset(loader.load(environ={}))
    sk = random_skeleton(np.random.default_rng(7), 6)
    try:
        assert kernel.attach(sk)
        q = random_q(np.random.default_rng(8), sk)
        kin = sk.forward(q)
        joints, points = np.arange(len(sk.joints)), np.full((len(sk.joints), 3), 0.1)
        expected = sk._compiled.point_jacobians(kin, joints, points)
        copies = (copy.deepcopy(kin), pickle.loads(pickle.dumps(kin)))
        kin._cache["kernel"][:] = np.nan  # the original's buffer overwritten
        for other in copies:
            got = sk._compiled.point_jacobians(other, joints, points)
            for a, b in zip(got, expected, strict=True):
                assert worst(a, b) == 0.0
    finally:
        kernel.detach(sk)
        kernel.reset(previous)


def test_an_attached_skeleton_copies_and_pickles(library):
    import copy
    import pickle

    previous = kernel.reset(loader.load(environ={}))
    sk = random_skeleton(np.random.default_rng(5), 5)
    try:
        assert kernel.attach(sk)
        q = random_q(np.random.default_rng(6), sk)
        for other in (copy.deepcopy(sk), pickle.loads(pickle.dumps(sk))):
            assert other._compiled is not None and other._compiled.skeleton is other
            assert other._compiled.library is kernel.loaded().library  # (attached again)
            assert "kernel" in other.forward(q)._cache  # (through the kernel)
            assert worst(other.forward(q).positions, sk.forward(q).positions) == 0.0
        kept = {"packed": kernel.prepare(sk), "skeleton": sk}  # (as a solver's caches hold it)
        for other in (copy.deepcopy(kept), pickle.loads(pickle.dumps(kept))):
            assert other["packed"].skeleton is other["skeleton"]
            assert worst(other["packed"].forward(q).positions, sk.forward(q).positions) == 0.0
    finally:
        kernel.detach(sk)
        kernel.reset(previous)


@pytest.mark.parametrize(("spine", "behind", "down"), [("coupled8", 0.04, 0.15),
                                                       ("coupled24", 0.03, 0.12)])
def test_both_paths_escape_a_symmetric_saddle_to_the_same_side(library, spine, behind, down):
    """The isolated spine's head goal on its plane of symmetry, behind and below the head:
    the solve stops on a saddle whose escape direction's slope is noise (the two paths'
    slopes of opposite signs, 0.5e-6-0.7e-6 of the level's size, once sent them to opposite
    sides, 0.2 rad apart); both paths end at the same pose, to round-off."""
    model = build_model(spine, "spine")
    sk = model.skeleton
    joint, point = model.sites["head"]
    head = sk.forward(sk.zero()).point(sk.index[joint], np.array(point))
    goal = head + np.array([0.0, behind, -down])

    def solved(setting: str):
        task = PositionTask(name="head", effector=joint, point=np.array(point), goal=goal)
        solver = Solver(sk, [task], model.equalities, model.inequalities, damping=0.1,
                        lexicographic_newton=False, kernel=setting)
        return solver, solver.solve(sk.zero(), max_iterations=30, tolerance=1e-4,
                                    min_progress=0.01)

    _, reference = solved("numpy")
    previous = kernel.reset(loader.load(environ={}))
    try:
        compiled, result = solved("auto")
        assert compiled.kernel_status == f"compiled kernel ({loader.platform_tag()})"
    finally:
        kernel.reset(previous)
    assert any(r.escape for r in reference.iterations)
    assert [r.escape for r in result.iterations] == [r.escape for r in reference.iterations]
    assert worst(result.q, reference.q) <= 1e-6
    assert abs(result.errors[0] - reference.errors[0]) <= 1e-9


def test_a_level_made_with_its_scale_is_the_dataclass_made():
    """:meth:`Level.scaled` (the kernel's levels) writes every field the dataclass has, as its
    ``__init__`` does: equal, with the same fields and the level still frozen."""
    import dataclasses

    jacobian, target = np.arange(6.0).reshape(2, 3), np.array([0.5, -1.0])
    made, reference = Level.scaled(3, jacobian, target, 0.25), Level(3, jacobian, target, 0.25)
    assert vars(made).keys() == {f.name for f in dataclasses.fields(Level)}
    assert all(getattr(made, f.name) is getattr(reference, f.name)
               for f in dataclasses.fields(Level))
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.scale = 1.0
