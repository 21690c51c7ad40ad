"""shared_pool.SharedExecutor: side work and a client's items on one executor, each client seeing only its own
outcomes with its own indices, follow-up items of both joining the same queue."""

from __future__ import annotations

import operator

import pytest

from motorbench.executors import make_executor
from motorbench.shared_pool import SharedExecutor


@pytest.mark.parametrize("name", ["inline", "process"])
def test_each_client_gets_its_own_outcomes_indices_and_follow_ups(name):
    side_seen, main_seen = [], []

    def side_then(outcome):
        side_seen.append((outcome.index, outcome.item, outcome.result))
        return [outcome.item * 10] if outcome.item < 10 else []

    def main_then(outcome):
        main_seen.append((outcome.index, outcome.item, outcome.result))
        return [outcome.item * 10] if outcome.item == -3 else []

    main_items = [-3, -4, 5]
    with make_executor(name, workers=2) as pool:
        shared = SharedExecutor(pool, side_jobs=[1, 2], side_fn=operator.neg, side_then=side_then)
        assert shared.name == pool.name
        outcomes = list(shared.map_unordered(abs, main_items, then=main_then))
        again = list(shared.map_unordered(abs, [7]))  # side jobs are started by the first call only
    assert sorted((o.index, o.item, o.result) for o in outcomes) == [(0, -3, 3), (1, -4, 4), (2, 5, 5), (3, -30, 30)]
    assert sorted(main_seen) == sorted((o.index, o.item, o.result) for o in outcomes)
    # follow-ups are numbered in the order they were returned (completion order on a pool)
    assert sorted(side_seen)[:2] == [(0, 1, -1), (1, 2, -2)] and sorted(i for i, _, _ in side_seen) == [0, 1, 2, 3]
    assert sorted((item, result) for _, item, result in side_seen) == [(1, -1), (2, -2), (10, -10), (20, -20)]
    assert [(o.index, o.item, o.result) for o in again] == [(0, 7, 7)] and len(side_seen) == 4


def test_a_failing_side_job_reaches_only_the_side_client():
    side_seen = []
    with make_executor("inline") as pool:
        shared = SharedExecutor(pool, side_jobs=["x"], side_fn=operator.neg,
                                side_then=lambda o: side_seen.append(o) or [])
        outcomes = list(shared.map_unordered(abs, [-1]))
    assert [(o.item, o.result) for o in outcomes] == [(-1, 1)]
    assert len(side_seen) == 1 and not side_seen[0].ok and "TypeError" in str(side_seen[0].error.type_name)


def test_side_jobs_added_before_the_start_run_after_the_given_ones_and_not_after_it():
    side_seen: list[tuple[int, int]] = []
    with make_executor("inline") as pool:
        shared = SharedExecutor(pool, side_jobs=[1], side_fn=operator.neg,
                                side_then=lambda o: side_seen.append((o.index, o.result)) or [])
        shared.add_side_jobs([2, 3])
        outcomes = shared.map_unordered(abs, [-4])
        assert [(o.item, o.result) for o in outcomes] == [(-4, 4)]
        with pytest.raises(RuntimeError, match="before the shared executor starts"):
            shared.add_side_jobs([5])
    assert side_seen == [(0, -1), (1, -2), (2, -3)]  # inline: in the order submitted, before the client's item
