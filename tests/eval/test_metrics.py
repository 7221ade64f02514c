"""Pure metrics of the experiments: ARI, 1-D and cosine clusterings, projections, reallocation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lgtc.eval.metrics import (
    adjusted_rand_index,
    cluster_1d_gaps,
    cluster_cosine,
    co_cluster_jaccard,
    normalized_projection,
    ones_direction,
    principal_direction,
    reallocation_time,
)
from lgtc.experiments.discharge import pick_drained_agent


# ---------------------------------------------------------------------- ARI
def test_ari_identical_up_to_relabeling_is_one():
    a = [0, 0, 1, 1, 2, 2, 2]
    assert adjusted_rand_index(a, [5, 5, 3, 3, 9, 9, 9]) == pytest.approx(1.0)
    assert adjusted_rand_index(a, ["x", "x", "y", "y", "z", "z", "z"]) == pytest.approx(1.0)


def test_ari_hand_computed_contingency_table():
    # Table rows a = {0, 1}, columns b = {0, 1, 2}: [[2, 1, 0], [0, 1, 2]].
    # sum C(n_ij, 2) = 1 + 1 = 2; rows: C(3,2) + C(3,2) = 6; columns: 3 * C(2,2) = 3;
    # C(6, 2) = 15; E = 6 * 3 / 15 = 1.2; max = (6 + 3) / 2 = 4.5 -> (2 - 1.2) / 3.3 = 8/33.
    a, b = [0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 2, 2]
    assert adjusted_rand_index(a, b) == pytest.approx(8 / 33)
    assert adjusted_rand_index(b, a) == pytest.approx(8 / 33)  # symmetric


def test_ari_independent_random_labelings_near_zero():
    rng = np.random.default_rng(0)
    vals = [adjusted_rand_index(rng.integers(0, 4, 3000), rng.integers(0, 3, 3000)) for _ in range(5)]  # fmt: skip
    assert abs(float(np.mean(vals))) < 0.005 and max(abs(v) for v in vals) < 0.01


def test_ari_degenerate_cases_and_errors():
    assert adjusted_rand_index([1, 1, 1], [2, 2, 2]) == 1.0  # one group each: same partition
    assert adjusted_rand_index([0, 1, 2], [7, 8, 9]) == 1.0  # all singletons
    assert adjusted_rand_index([0, 0, 0, 0], [0, 1, 0, 1]) == pytest.approx(0.0)
    assert adjusted_rand_index([3], [4]) == 1.0
    with pytest.raises(ValueError, match="lengths"):
        adjusted_rand_index([0, 1], [0])


# ---------------------------------------------------------------------- clusterings
def test_cluster_1d_gaps():
    v = [0.9, 0.1, 0.52, 0.11, 0.5]
    assert cluster_1d_gaps(v, 3) == [2, 0, 1, 0, 1]
    assert cluster_1d_gaps(v, 1) == [0] * 5
    assert cluster_1d_gaps([1.0, 1.0, 2.0], 3) == [0, 0, 1]  # fewer distinct values than k
    with pytest.raises(ValueError, match="k="):
        cluster_1d_gaps(v, 0)


def test_cluster_cosine_recovers_directions():
    rng = np.random.default_rng(1)
    dirs = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, -1.0, 1.0]])
    truth = [0, 1, 2, 0, 1, 2, 2, 0]
    x = np.stack([dirs[g] * rng.uniform(0.5, 2) + 0.05 * rng.normal(size=4) for g in truth])
    assert adjusted_rand_index(cluster_cosine(x, 3), truth) == pytest.approx(1.0)
    assert cluster_cosine(x, 8) == list(range(8))


def test_normalized_projection_and_directions():
    x = np.array([[[2.0, 0.0], [0.0, 0.0]], [[1.0, 1.0], [-3.0, 0.0]]])  # [T=2, N=2, F=2]
    p = normalized_projection(x, np.array([1.0, 0.0]))
    assert p[0, 0] == pytest.approx(1.0) and math.isnan(p[0, 1])  # zero state -> NaN
    assert p[1, 0] == pytest.approx(1 / math.sqrt(2)) and p[1, 1] == pytest.approx(-1.0)
    assert normalized_projection(5 * x, np.array([3.0, 0.0]))[1, 0] == pytest.approx(p[1, 0])
    assert np.linalg.norm(ones_direction(64)) == pytest.approx(1.0)
    u = principal_direction(x)
    assert np.linalg.norm(u) == pytest.approx(1.0) and u[np.argmax(np.abs(u))] > 0
    with pytest.raises(ValueError, match="direction"):
        normalized_projection(x, np.zeros(2))


# ---------------------------------------------------------------------- reallocation
T_, F_ = True, False


@pytest.mark.parametrize(
    ("timeline", "drain", "hold", "expected"),
    [
        ([T_, T_, F_, F_, F_, T_, T_, T_], 2, 1, 3 * 0.5),  # re-covered 3 steps after the drain
        ([T_, T_, T_, T_], 1, 1, 0.0),  # the drain left every consumer covered
        ([T_, T_, F_, F_], 2, 1, None),  # never re-covered
        ([T_, F_, T_, F_, F_, T_, T_, T_, T_], 1, 3, 4 * 0.5),  # a 1-step blip does not count
        ([F_, F_, T_, T_], 0, 5, 2 * 0.5),  # a run to the end counts even if shorter than hold
        ([T_, F_, T_, F_], 1, 2, None),  # the last run (length 0) is not covered
    ],
)
def test_reallocation_time_hand_built(timeline, drain, hold, expected):
    got = reallocation_time(timeline, drain, 0.5, hold)
    assert got == (None if expected is None else pytest.approx(expected))


def test_reallocation_time_errors():
    with pytest.raises(ValueError, match="drain_step"):
        reallocation_time([True], 1, 0.05)
    with pytest.raises(ValueError, match="dt"):
        reallocation_time([True], 0, 0.0)
    with pytest.raises(ValueError, match="hold"):
        reallocation_time([True], 0, 0.05, hold=0)


def test_pick_drained_agent_rule():
    cpos = np.array([[0.0, 0.0], [1.0, 0.0]])
    rad = np.array([0.2, 0.2])
    on = np.ones(4, dtype=bool)
    pos = np.array([[0.05, 0.0], [0.0, 0.05], [0.95, 0.0], [0.5, 0.5]])  # 2 at c0, 1 at c1
    assert pick_drained_agent(pos, on, cpos, rad)[0] == 2
    pos2 = np.array([[0.05, 0.0], [0.0, 0.05], [0.95, 0.0], [1.0, 0.1]])  # nobody alone
    agent, rule = pick_drained_agent(pos2, on, cpos, rad)
    assert agent == 0 and "smallest group" in rule
    far = np.full((4, 2), 0.5) + np.array([[0.0], [0.1], [0.2], [-0.05]])
    assert pick_drained_agent(far, on, cpos, rad) == (3, "nearest to a consumer (nobody inside an area)")  # fmt: skip


def test_co_cluster_jaccard_counts_kept_mates():
    # item 0 is grouped with {1, 2} and then with {2, 3}: one kept of three -> 1/3
    assert co_cluster_jaccard([0, 0, 0, 1, 1], [5, 6, 5, 5, 6], 0) == pytest.approx(1 / 3)
    # relabelling alone changes nothing; alone both times counts as kept
    assert co_cluster_jaccard([0, 0, 1], [7, 7, 3], 1) == 1.0
    assert co_cluster_jaccard([0, 1, 2], [2, 0, 1], 2) == 1.0
    # moved from {1} to nobody: nothing kept
    assert co_cluster_jaccard([0, 0, 1], [0, 1, 2], 0) == 0.0
    with pytest.raises(ValueError, match="lengths"):
        co_cluster_jaccard([0, 1], [0], 0)
    with pytest.raises(ValueError, match="i=3"):
        co_cluster_jaccard([0, 1], [0, 1], 3)
