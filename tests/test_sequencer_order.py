"""The visiting order: a permutation, deterministic, much shorter than the order given."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sequencer.order import move_time, shortest_order, tour_cost

V, A = 0.025, 0.25


def test_move_time_is_the_trapezoid() -> None:
    assert move_time(0.0, V, A) == 0.0
    d_full = V * V / A
    assert move_time(d_full, V, A) == pytest.approx(2 * np.sqrt(d_full / A))
    assert move_time(0.1, V, A) == pytest.approx(0.1 / V + V / A)


@pytest.mark.parametrize("closed", [True, False])
def test_order_is_a_short_permutation(closed: bool) -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 0.1, (400, 6))
    home = np.full(6, 0.05)
    order = shortest_order(pts, home, V, A, closed=closed)
    assert sorted(order.tolist()) == list(range(400))
    np.testing.assert_array_equal(order, shortest_order(pts, home, V, A, closed=closed))
    tail = [home] if closed else []
    given = tour_cost(np.vstack([home, pts, *tail]), V, A)
    ours = tour_cost(np.vstack([home, pts[order], *tail]), V, A)
    assert ours < 0.45 * given


def test_small_tours_are_optimal() -> None:
    rng = np.random.default_rng(4)
    pts = rng.uniform(0, 0.1, (7, 6))
    home = np.zeros(6)
    order = shortest_order(pts, home, V, A)
    best = min(
        tour_cost(np.vstack([home, pts[list(p)], home]), V, A)
        for p in itertools.permutations(range(7))
    )
    ours = tour_cost(np.vstack([home, pts[order], home]), V, A)
    assert ours <= 1.05 * best
    assert shortest_order(pts[:1], home, V, A).tolist() == [0]
