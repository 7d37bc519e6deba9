import math

import numpy as np
import torch

from training.strategy import cvae


def _tiny():
    """No hidden layer, z in R^1, hand-set weights: z = mu + eps sd = 0.5 + 1 * 0.5 = 1."""
    net = cvae.CVAE(hidden=(), z_dim=1)
    with torch.no_grad():
        enc, dec = net.encoder[0], net.decoder[0]
        enc.weight.zero_()
        enc.bias.copy_(torch.tensor([0.5, math.log(0.25)]))
        dec.weight.zero_()
        dec.weight[:, cvae.O_DIM] = torch.tensor([1.0, 0, 0, 0, 0, 0.2, -0.1])
        dec.bias.copy_(torch.tensor([0, 0, 0, 0, 0, 0.5, 0.0]))
    return net


def test_loss_matches_hand_computed_value():
    net = _tiny()
    o = torch.randn(1, cvae.O_DIM)            # the weights ignore o
    c = torch.tensor([[1.0, 0, 0, 0, 0, 0.5, 0.1]])
    total, parts = net.loss(o, c, eps=torch.ones(1, 1))
    # logits (1, 0, 0, 0, 0), landing (0.7, -0.1)
    ce = math.log(math.e + 4) - 1
    mse = 0.2 ** 2 + 0.2 ** 2
    kl = 0.5 * (0.25 + 0.25 - 1 - math.log(0.25))
    assert net.kl_weight == 0.01
    assert math.isclose(parts["ce"], ce, rel_tol=1e-6)
    assert math.isclose(parts["mse"], mse, rel_tol=1e-5)
    assert math.isclose(parts["kl"], kl, rel_tol=1e-6)
    assert math.isclose(total.item(), ce + mse + 0.01 * kl, rel_tol=1e-6)


def test_sample_gives_one_hot_and_a_landing_on_the_far_half():
    net = cvae.CVAE(hidden=(16,), z_dim=2)
    with torch.no_grad():
        net.decoder[-1].bias[5:] = torch.tensor([5.0, -3.0])     # far off the table
    c = net.sample(np.random.default_rng(0).normal(size=(50, 18)), np.random.default_rng(1))
    assert np.all(c[:, :5].sum(1) == 1) and set(np.unique(c[:, :5])) == {0.0, 1.0}
    assert np.all((c[:, 5] > 0) & (c[:, 5] <= 1.37)) and np.all(np.abs(c[:, 6]) <= 0.7625)
