"""The compiled exact step (``cs_exact_step``) against its oracle, the numpy
:func:`solver.active_set.exact_step`, and whole solves routed through the kernel.

Single steps: recorded from real solves (the balance scenario on the four humanoids, warm-
started periodic frames, the isolated spine), random problems with hard rows (hypothesis) and
degenerate ones (their tolerances said where they are set).  A recorded step that ends below
every level's iteration cap is the same step: dq and each level's partial step to 1e-10, the
same working sets (their rows; the order in which rows that tie to round-off joined may
differ, e.g. a body's mirrored rows), active and recovered rows, ranks, active-set changes
and predictor iterations.  A capped step (a second-order correction's budget spent) is
feasible but not optimal, and which of its capped answers is kept is decided by violations
at round-off (1e-18 against 1e-20): there the kernel's answer is only checked feasible.
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest
from conftest import seeds
from hypothesis import given, settings
from step_cases import degenerate_cases, held_cases, random_case, recorded_cases

from benchmarks.kernel import step_arguments
from solver import active_set, kernel
from solver.body.models import SPINES, build_model
from solver.body.scenarios import balance, isolated, periodic
from solver.kernel import loader
from solver.kernel import step as binding
from solver.kernel.compiled import placed_rows as compiled_placed
from solver.kernel.step import compiled_exact_step

TOLERANCE = 1e-10


@pytest.fixture(scope="module")
def library(compiled_kernel):
    """The kernel's library (conftest's ``compiled_kernel``: skipped where it cannot load)."""
    return compiled_kernel.library


@pytest.fixture
def routed(library):
    """The process's kernel set to this module's library for one test (whatever the
    environment forces, as ``COUPLED_SPINE_KERNEL=numpy`` does), put back after."""
    previous = kernel.reset(loader.Loaded(library, "compiled kernel (the test's)"))
    yield library
    kernel.reset(previous)


def assert_same_step(library, case) -> bool:
    """The kernel's step is numpy's (uncapped), or feasible (capped); returns whether it was
    capped."""
    ref = case.numpy()
    got = compiled_exact_step(library, *case.args)
    rows = case.args[4]
    assert got.ranks == ref.ranks, case.name
    assert got.capped == ref.capped, case.name
    if ref.capped:
        assert np.max(rows.A @ got.dq - rows.b, initial=0.0) <= 1e-8, case.name
        return True
    assert np.max(np.abs(got.dq - ref.dq), initial=0.0) <= TOLERANCE, case.name
    for a, b in zip(got.partial, ref.partial, strict=True):
        assert np.max(np.abs(a - b), initial=0.0) <= TOLERANCE, case.name
    # (The same rows; their order may differ where mirrored rows tie to round-off.)
    assert [sorted(w) for w in got.working] == [sorted(w) for w in ref.working], case.name
    assert got.active == ref.active, case.name
    assert got.recovered == ref.recovered, case.name
    assert got.changes == ref.changes, case.name
    assert got.predictor_iterations == ref.predictor_iterations, case.name
    return False


# -- single steps ----------------------------------------------------------------------------


def test_recorded_steps_of_real_solves_match_numpy(library):
    cases = recorded_cases()
    capped = [assert_same_step(library, case) for case in cases]
    assert len(cases) > 200
    assert sum(capped) < len(cases) / 4  # (most are the same step, checked in full)
    names = " ".join(case.name for case in cases)
    for label in ("balance", "periodic phase", "isolated spine"):
        assert label in names


def test_the_packed_call_is_the_step_of_its_slots(library):
    """The binding's one-pointer call (cs_exact_step_packed) is cs_exact_step of the
    arguments in its slots, the call the cross driver checks on every platform: the same
    outputs, bit for bit, over every tenth recorded step."""
    cases = recorded_cases()[::10]
    assert len(cases) > 20
    for case in cases:
        got = compiled_exact_step(library, *case.args)
        bound = inspect.signature(active_set.exact_step).bind(*case.args)
        bound.apply_defaults()
        levels, basis, rows = bound.arguments["levels"], bound.arguments["basis"], \
            bound.arguments["rows"]
        buf = binding._buffers(len(levels), *basis.shape, len(rows.b),
                               sum(len(level.target) for level in levels))
        slots = buf.call.tolist()
        nl, used = len(levels), int(buf.working_counts[:len(levels)].sum())
        outputs = (buf.dq, buf.partial[:nl], buf.ranks[:nl], buf.working_counts[:nl],
                   buf.working[:used], buf.stats)
        packed = [np.copy(a) for a in outputs]
        for a in outputs:
            a.fill(-7)
        code = library.cs_exact_step(*slots[:16], float(bound.arguments["rank_tol"]),
                                     *slots[16:])
        assert code == 0, case.name
        assert np.array_equal(buf.dq, got.dq), case.name
        for a, b in zip(outputs, packed, strict=True):
            assert np.array_equal(a, b), case.name


def test_a_step_of_the_kernels_levels_reads_them_in_place(library):
    """A step of the levels of the kernel's evaluation (all of them, or the first ones: a
    correction's) reads their rows where the evaluation left them (placed_rows); it is the
    step of the same rows copied, bit for bit, and levels made anew are copied."""
    scenario = balance(build_model("coupled24"))
    solver = scenario.solver
    solver.solve(scenario.q0, max_iterations=3)  # (its step's arguments made once)
    compiled = solver._route._compiled
    packed = solver._packed(compiled)
    (levels, _, _), _, _ = compiled.evaluate(scenario.q0 + 0.01, packed)
    args = step_arguments(solver, scenario.q0)[1:]
    for first in (levels, levels[:2]):
        assert compiled_placed(first) is not None
        anew = [dataclasses.replace(level) for level in first]
        assert compiled_placed(anew) is None
        damping = [0.05] * len(first)
        placed = compiled_exact_step(library, first, args[0], args[1], damping, *args[3:])
        copied = compiled_exact_step(library, anew, args[0], args[1], damping, *args[3:])
        assert np.array_equal(placed.dq, copied.dq)
        assert placed.working == copied.working and placed.active == copied.active


def test_steps_holding_unrecruited_dofs_match_numpy(library):
    """Solves that hold the dofs no task recruits (the add-on's): a basis with exact zero rows
    and box rows that are zero in it; every step is numpy's (1e-10, the same working sets,
    active rows and counts)."""
    cases = held_cases()
    assert len(cases) > 50
    for case in cases:
        basis, rows = case.args[1], case.args[4]
        held = ~np.any(basis != 0.0, axis=1)
        assert held.any() and not np.any(rows.AB[rows.user:][np.tile(held, 2)])
    capped = [assert_same_step(library, case) for case in cases]
    assert not any(capped)


def _feasible(case, step, tolerance: float = 1e-8) -> bool:
    rows = case.args[4]
    over = rows.A @ step.dq - rows.b
    over[list(step.recovered)] = 0.0  # (a row past its bound at the start may stay past it)
    return bool(np.max(over, initial=0.0) <= tolerance)


@settings(max_examples=300, deadline=None)
@given(seed=seeds)
def test_random_steps_with_hard_rows_agree_with_numpy(library, seed):
    """Random problems are often ill-conditioned (undamped levels regularised only by the
    floor, rows nearly dependent, multipliers zero to round-off): the same ranks, the
    kernel's step feasible to 1e-7 (an undamped level's H^-1 is 1e6 its scale: its rows
    are met to about 1e-8), and, where numpy's is feasible and neither is capped, the step
    to 1e-7 (see the next test for how often to 1e-10).  (numpy's own step can end past a
    row: from seeds of three rows in two dimensions, round-off let its Cholesky test take
    the third for independent.)"""
    case = random_case(seed)
    ref = case.numpy()
    got = compiled_exact_step(library, *case.args)
    assert got.ranks == ref.ranks
    assert _feasible(case, got, 1e-7)
    if _feasible(case, ref, 1e-7) and not (ref.capped or got.capped):
        assert np.max(np.abs(got.dq - ref.dq), initial=0.0) <= 1e-7


def test_most_random_steps_are_the_same_step(library):
    """Of 600 random problems, the uncapped steps with every level damped are numpy's step
    (1e-10, the same working sets, changes and predictor iterations) in at least 95 %."""
    same = total = 0
    for seed in range(600):
        case = random_case(seed)
        if min(case.args[3], default=1.0) == 0.0 or case.numpy().capped:
            continue
        total += 1
        try:
            assert_same_step(library, case)
            same += 1
        except AssertionError:
            pass
    assert total > 200
    assert same >= 0.95 * total, f"{same} of {total}"


def _canonical(case, working) -> list[set[int]]:
    """Each working set's rows, a duplicated row named by its first copy."""
    A = case.args[4].A
    first = [int(np.flatnonzero(np.all(A[i] == A, axis=1))[0]) for i in range(len(A))]
    return [{first[i] for i in w} for w in working]


@pytest.mark.parametrize("case", list(degenerate_cases()), ids=lambda case: case.name)
def test_degenerate_steps_match_numpy(library, case):
    """To 1e-9 (every row active in an undamped level: a Gram matrix conditioned about
    1e12, numpy's own answer is zero only to about 1e-10), the same working sets up to which
    copy of a duplicated row joined."""
    ref = case.numpy()
    got = compiled_exact_step(library, *case.args)
    assert got.ranks == ref.ranks
    assert got.capped == ref.capped
    assert np.max(np.abs(got.dq - ref.dq), initial=0.0) <= 1e-9
    assert _canonical(case, got.working) == _canonical(case, ref.working)
    assert got.recovered == ref.recovered


def test_the_hook_routes_exact_step_and_is_off_by_default(routed):
    assert active_set.compiled_step is None
    case = next(iter(degenerate_cases()))
    assert kernel.attach_step()
    try:
        assert active_set.compiled_step is not None
        routed = active_set.exact_step(*case.args)
    finally:
        kernel.detach_step()
    assert active_set.compiled_step is None
    assert np.max(np.abs(routed.dq - case.numpy().dq)) <= TOLERANCE


def test_a_seed_outside_the_rows_is_refused(library):
    from solver.kernel.step import StepError

    case = next(iter(degenerate_cases()))
    args = list(case.args)
    args[8] = [(len(args[4].b),)]  # one past the last row
    with pytest.raises(StepError, match="returned -1"):
        compiled_exact_step(library, *args)


def test_a_step_the_kernel_refuses_is_the_numpy_step(routed, caplog):
    """Should the kernel refuse a step (no scratch memory, say), the hook answers with the
    numpy step and says so once: never an exception."""
    from solver.kernel import step as binding

    case = next(iter(degenerate_cases()))
    kernel.attach_step()
    try:
        with caplog.at_level("WARNING"):
            routed = active_set.exact_step(*case.args)
            assert not caplog.records  # (a step the kernel made: nothing said)
            step = active_set.compiled_step

            def refusing(*_args, **_kwargs):
                raise binding.StepError("exact step: the compiled kernel returned -3")

            original, binding.compiled_exact_step = binding.compiled_exact_step, refusing
            try:
                fallen = step(*case.args)
                again = step(*case.args)
            finally:
                binding.compiled_exact_step = original
    finally:
        kernel.detach_step()
    reference = case.numpy()
    assert np.max(np.abs(fallen.dq - reference.dq)) == 0.0
    assert np.max(np.abs(again.dq - reference.dq)) == 0.0
    assert np.max(np.abs(routed.dq - reference.dq)) <= TOLERANCE
    assert len([r for r in caplog.records if "numpy path" in r.getMessage()]) == 1


def test_an_old_binary_is_refused_by_its_version(library, tmp_path):
    loaded = loader.load(abi=1, environ={})
    assert not loaded.compiled
    assert f"ABI version is {loader.ABI_VERSION}, this solver needs 1" in loaded.description


# -- whole solves ----------------------------------------------------------------------------


def _solve_both(library, make, q0=None, iterations=40, phases=(None,)):
    """The same solve with ``kernel="numpy"`` and on the kernel (``kernel="auto"``, the
    default: forward, task rows and the step); the results of each frame."""
    out = []
    previous = kernel.reset(loader.Loaded(library, "compiled kernel (the test's)"))
    try:
        for setting in ("numpy", "auto"):
            scenario = make(kernel=setting)
            assert scenario.solver.kernel_status.startswith(
                "compiled" if setting == "auto" else "numpy")
            q = scenario.q0 if q0 is None else q0
            results = []
            for phase in phases:
                if phase is not None:
                    scenario.set_phase(phase)
                result = scenario.solver.solve(q, max_iterations=iterations)
                results.append(result)
                q = result.q
            out.append(results)
    finally:
        kernel.reset(previous)
    return out


def assert_same_solve(a, b) -> None:
    """The same iterations and outcome, every level's error within the solver's tolerance
    (1e-6) plus 1e-4 of itself, the configuration within 1e-3: the balance and periodic goals
    of the lower levels are out of reach, and their iterates slide along a valley where the
    capped second-order corrections' round-off choices (see the module docstring) can move
    them apart (coupled8's balance: 1e-4 in q, 1e-5 in an error of 0.88 over 40 iterations;
    the 24-vertebra spines: 1e-11); the levels met agree to 1e-10.

    Where both solves meet every level, the pose that meets them is one of many (a redundant
    body), and which one round-off picks is not the kernel's to match: uncoupled24's balance
    splits at iteration 10 from a 1e-12 difference at iteration 5 when numpy runs on one BLAS
    thread (19 against 20 iterations, poses 0.045 rad apart; numpy on one thread against two
    splits there too). There the first five steps agree to 1e-9 and both end met."""
    if a.converged and b.converged:
        assert a.settled == b.settled
        for x, y in zip(a.iterations[:5], b.iterations[:5], strict=True):
            assert abs(x.step_norm - y.step_norm) <= 1e-9 * max(1.0, x.step_norm)
        for p in a.errors:
            assert a.errors[p] <= 1e-6 and b.errors[p] <= 1e-6, p
        return
    assert len(a.iterations) == len(b.iterations)
    assert (a.converged, a.settled) == (b.converged, b.settled)
    np.testing.assert_allclose(b.q, a.q, atol=1e-3)
    for p in a.errors:
        assert abs(a.errors[p] - b.errors[p]) <= 1e-6 + 1e-4 * a.errors[p], p


@pytest.mark.parametrize("spine", SPINES)
def test_balance_solves_on_the_kernel_end_where_numpy_does(library, spine):
    numpy_results, kernel_results = _solve_both(
        library, lambda **options: balance(build_model(spine), **options))
    for a, b in zip(numpy_results, kernel_results, strict=True):
        assert_same_solve(a, b)


def test_periodic_frames_on_the_kernel_follow_numpy(library):
    numpy_results, kernel_results = _solve_both(
        library, lambda **options: periodic(build_model("coupled24"), **options),
        phases=(0.0, 0.05, 0.1))
    for a, b in zip(numpy_results, kernel_results, strict=True):
        assert_same_solve(a, b)


def test_the_isolated_spine_on_the_kernel_follows_numpy(library):
    numpy_results, kernel_results = _solve_both(
        library, lambda **options: isolated(build_model("coupled24", "spine"), **options))
    for a, b in zip(numpy_results, kernel_results, strict=True):
        assert_same_solve(a, b)
