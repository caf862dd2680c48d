"""Ranking, elites, subpopulations and the frames clock."""

import numpy as np

from serl_ros.core.population import frames_fraction, rank, split_population


def test_rank_is_best_first_and_stable_on_ties():
    assert rank(np.array([3.0, 7.0, 3.0, 9.0])).tolist() == [3, 1, 0, 2]


def test_split_ten_with_two_elites():
    f = np.array([5, 1, 9, 3, 7, 0, 8, 2, 6, 4], dtype=float)
    s = split_population(f, 2)
    assert s.order.tolist() == [2, 6, 4, 8, 0, 9, 3, 7, 1, 5]
    assert s.elites.tolist() == [2, 6]
    assert s.subpops[0].tolist() == [2, 6, 4, 8, 0]  # better half
    assert s.subpops[1].tolist() == [9, 3, 7, 1, 5]  # worse half
    assert s.non_elite(0).tolist() == [4, 8, 0]
    assert s.non_elite(1).tolist() == [9, 3, 7, 1, 5]
    assert s.worst == 5


def test_split_odd_population():
    s = split_population(np.array([1.0, 2.0, 3.0]), 1)
    assert s.subpops[0].tolist() == [2] and s.subpops[1].tolist() == [1, 0]
    assert s.non_elite(0).tolist() == []


def test_frames_fraction_is_clipped():
    assert frames_fraction(250, 1000) == 0.25
    assert frames_fraction(1500, 1000) == 1.0
    assert frames_fraction(0, 1000) == 0.0
