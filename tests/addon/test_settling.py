"""When a periodic bake has settled: the change per cycle and the distance still to go."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("bpy")

from coupled_spine_addon.solving.settling import SAME_GOAL, Settling

P = 4  # frames per cycle
GOALS = [{"hand": np.array([0.1 * i, 0.2, 0.3])} for i in range(P)]


def _feed(watch: Settling, q: np.ndarray, goals=GOALS) -> list[bool]:
    """Every frame of ``q`` (frames x dofs) in order; ``settled`` after each whole cycle."""
    out = []
    for k in range(len(q)):
        same = watch.same_goals(k, goals[k % P])
        watch.frame_done(k, q, same)
        if (k + 1) % P == 0:
            out.append(watch.settled)
    return out


def _orbit(cycles: int, rho: float, offset: float) -> np.ndarray:
    """Postures approaching a periodic orbit: cycle c is the orbit plus rho^c times an offset."""
    rng = np.random.default_rng(1)
    orbit = rng.normal(size=(P, 3))
    direction = np.array([1.0, 0.0, 0.0])
    return np.concatenate([orbit + offset * rho**c * direction for c in range(cycles)])


def test_settles_once_the_estimated_distance_to_the_orbit_is_within_tolerance():
    rho, offset, tol = 0.5, 1.0, 1e-3
    q = _orbit(16, rho, offset)
    settled = _feed(Settling(P, tol), q)
    # Cycle c changes by d_c = offset rho^(c-1) (1 - rho) from the one before; with two such
    # cycles measured, the distance still to go is d_c / (1 - rho) = offset rho^(c-1).
    first = next(c for c in range(2, 16) if offset * rho ** (c - 1) <= tol)
    assert settled == [c >= first for c in range(16)]
    watch = Settling(P, tol)
    _feed(watch, q[: (first + 1) * P])
    assert watch.change == pytest.approx(offset * rho ** (first - 1) * (1 - rho))
    assert watch.remaining == pytest.approx(offset * rho ** (first - 1))


def test_a_change_that_does_not_shrink_never_settles_and_none_settles_at_once():
    wandering = np.concatenate([_orbit(1, 1.0, 0.0) + 1e-9 * c for c in range(8)])
    assert not any(_feed(Settling(P, 1e-3), wandering))
    still = _orbit(3, 0.0, 0.0)
    assert _feed(Settling(P, 1e-12), still) == [False, True, True]


def test_goals_that_differ_from_a_period_before_unsettle_and_restart_the_count():
    q = _orbit(3, 0.0, 0.0)
    moved = [dict(g) for g in GOALS]
    watch = Settling(P, 1e-6)
    _feed(watch, q[: 2 * P])
    assert watch.settled
    k = 2 * P + 1
    moved[k % P] = {"hand": GOALS[k % P]["hand"] + 10 * SAME_GOAL}
    assert watch.same_goals(2 * P, GOALS[0])
    assert not watch.same_goals(k, moved[k % P])
    watch.frame_done(k, q, False)
    assert not watch.settled
    # Round-off is not a change; another task is.
    assert watch.same_goals(k + P, {"hand": moved[k % P]["hand"] + 0.1 * SAME_GOAL})
    assert not watch.same_goals(k + 2 * P, {"hand": moved[k % P]["hand"], "foot": np.zeros(3)})


def test_the_mask_measures_only_the_chosen_dofs():
    q = _orbit(6, 0.5, 1.0)
    masked = Settling(P, 1e-3, mask=np.array([False, True, True]))  # the offset is dof 0
    assert _feed(masked, q)[2:] == [True] * 4
    assert masked.change == 0.0 and masked.remaining == 0.0


@pytest.mark.parametrize("period, tol", [(0, 1e-6), (2.5, 1e-6), (4, 0.0), (4, math.nan)])
def test_bad_settings_are_refused(period, tol):
    with pytest.raises(ValueError):
        Settling(period, tol)
