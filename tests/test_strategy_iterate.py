from pathlib import Path

import numpy as np
import pytest

from training.strategy import iterate
from training.strategy import stroke_model

OK, NET = stroke_model.SUCCESS, stroke_model.NET


def _records():
    # rally 0 (agent serves; opp receives first): opp, agent, opp, agent(net) -> opp wins
    # rally 1: agent, opp, agent, opp(net) -> agent wins
    # rally 2: agent(out) -> opp wins
    rows = [(0, 1, 0, OK), (0, 0, 1, OK), (0, 1, 2, OK), (0, 0, 3, NET),
            (1, 0, 0, OK), (1, 1, 1, OK), (1, 0, 2, OK), (1, 1, 3, NET),
            (2, 0, 0, stroke_model.OUT)]
    rally, player, stroke, outcome = (np.array(x) for x in zip(*rows))
    n = len(rows)
    return {"rally": rally, "player": player, "stroke": stroke, "outcome": outcome,
            "o": np.zeros((n, 18)), "c": np.zeros((n, 7))}, np.array([1, 0, 1])


def test_competition_keeps_the_agents_strokes_of_points_it_won():
    rec, winner = _records()
    keep = iterate.keep_mask(rec, winner, "competition")
    assert np.flatnonzero(keep).tolist() == [4, 6]


def test_competition_decisive_keeps_only_the_stroke_that_won_the_point():
    rec, winner = _records()
    # rally 1: agent stroke 0 was returned (not decisive), stroke 2 beat the opponent
    assert np.flatnonzero(iterate.keep_mask(rec, winner, "competition", "decisive")).tolist() == [6]
    with pytest.raises(ValueError, match="keep"):
        iterate.keep_mask(rec, winner, "competition", "best")


def test_config_refuses_an_unknown_keep_rule(tmp_path):
    from training.strategy import config as strategy_config

    text = (Path(__file__).resolve().parents[1] / "configs/strategy_tiny.yaml").read_text().replace(
        "explore: 0.2}", "explore: 0.2, keep: best}")
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(Exception, match="keep 'best'"):
        strategy_config.load(path)
    assert strategy_config.load((Path(__file__).resolve().parents[1] / "configs/strategy_tiny.yaml"), {"iterate.keep": "decisive"}).iterate.keep == "decisive"


def test_cooperation_keeps_the_agents_strokes_the_opponent_returned():
    rec, winner = _records()
    keep = iterate.keep_mask(rec, winner, "cooperation")
    # rally 0: agent stroke 1 returned by opp stroke 2; stroke 3 went in the net
    # rally 1: agent strokes 0 (returned) and 2 (opp then hit the net: not returned)
    assert np.flatnonzero(keep).tolist() == [1, 4]


def test_ppo_returns_are_the_sparse_point_reward_discounted():
    rec, winner = _records()
    idx, G = iterate.stroke_returns(rec, winner, "competition", gamma=0.5)
    got = dict(zip(idx.tolist(), G.tolist()))
    assert got == {1: -5.0, 3: -10.0, 4: 5.0, 6: 10.0, 8: -10.0}
    idx, G = iterate.stroke_returns(rec, winner, "cooperation", gamma=0.5)
    assert dict(zip(idx.tolist(), G.tolist())) == {1: 1.0, 3: 0.0, 4: 1.5, 6: 1.0, 8: 0.0}


def test_exploring_swaps_about_its_share_of_strokes_for_random_commands():
    class Always:          # forehand drive to one point
        def act(self, o, rng):
            c = np.zeros((len(o), 7))
            c[:, 0], c[:, 5:] = 1.0, (0.7, 0.1)
            return c

    c = iterate.Exploring(Always(), 0.3).act(np.zeros((4000, 18)), np.random.default_rng(0))
    swapped = np.any(c[:, 5:] != (0.7, 0.1), axis=1)
    assert abs(swapped.mean() - 0.3) < 0.03
    assert np.all(c[:, :5].sum(1) == 1) and np.all(np.abs(c[swapped, 6]) <= 0.7625)


def test_config_refuses_bad_recency_and_explore():
    from training.strategy import config as strategy_config

    tiny = Path(__file__).resolve().parents[1] / "configs/strategy_tiny.yaml"
    for key, value, msg in (("iterate.recency", 0.5, "recency"), ("iterate.explore", 1.0, "explore")):
        with pytest.raises(Exception, match=msg):
            strategy_config.load(tiny, {key: value})
