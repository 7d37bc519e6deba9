import numpy as np
import torch
from scipy import stats

from training.strategy import opponents


def test_random_op_is_uniform():
    n = 20000
    c = opponents.RandomOpponent().act(np.zeros((n, 18)), np.random.default_rng(0))
    assert np.all(c[:, :5].sum(1) == 1)
    assert stats.chisquare(c[:, :5].sum(0)).pvalue > 0.01
    assert stats.kstest(c[:, 5], stats.uniform(0, 1.37).cdf).pvalue > 0.01
    assert stats.kstest(c[:, 6], stats.uniform(-0.7625, 1.525).cdf).pvalue > 0.01


def _synthetic_obs(rng, n):
    o = np.zeros((n, 18))
    o[:, 7] = rng.uniform(-0.6, 0.6, n)         # opponent root y (own frame)
    o[:, 12] = rng.uniform(-1.7, -1.0, n)       # ball x
    o[:, 13] = rng.uniform(-0.7, 0.7, n)        # ball y
    o[:, 14] = rng.uniform(0.1, 0.55, n)        # ball z
    o[:, 15:] = rng.normal(size=(n, 3))
    return o


def test_video_op_reproduces_held_out_demonstrations_better_than_chance():
    torch.set_num_threads(1)    # small nets: threads only contend
    rng = np.random.default_rng(0)
    o = _synthetic_obs(rng, 1600)
    c = opponents.RulePlayer(noise=0.0).act(o, rng)
    train, test = slice(0, 1200), slice(1200, None)
    video = opponents.video_opponent(o[train], c[train], hidden=(32, 32), z_dim=2, steps=300, seed=0)
    got = video.act(o[test], np.random.default_rng(1))
    acc = np.mean(got[:, :5].argmax(1) == c[test, :5].argmax(1))
    assert acc > 0.5                              # chance: 0.2
    mse = np.mean(np.sum((got[:, 5:] - c[test, 5:]) ** 2, 1))
    chance = np.mean(np.sum((opponents.RandomOpponent().act(o[test], rng)[:, 5:] - c[test, 5:]) ** 2, 1))
    assert mse < 0.5 * chance
