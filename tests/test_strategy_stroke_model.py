import numpy as np
import pytest

from data_schemas.skills import SKILL_REGISTRY
from training.strategy import match, opponents
from training.strategy import stroke_model


def _known():
    K, F = len(SKILL_REGISTRY), len(stroke_model.FEATURES)
    rng = np.random.default_rng(5)
    return stroke_model.StrokeModel(
        w_success=rng.normal(size=(K, F)) * [1.0, 1.0, 0.5, 2.0, 1.0, 4.0, 2.0, 4.0] + [1.5, 0, 0, 0, 0, 0, 0, 0],
        fail_probs=np.tile([0.2, 0.5, 0.3], (K, 1)),
        var_coef=np.stack([np.full((K, 2), 0.01), np.full((K, 2), 0.02)], -1),
        speed_coef=np.stack([np.linspace(4, 14, K), np.full(K, 0.5)], 1), speed_sd=np.full(K, 0.4),
        spin_mean=np.array([150.0, -120, 60, 120, -100]), spin_sd=np.full(K, 5.0))


def _incoming(rng, n):
    pos = np.stack([rng.uniform(-1.7, -1.0, n), rng.uniform(-0.7, 0.7, n), rng.uniform(0.1, 0.5, n)], 1)
    vel = rng.normal(size=(n, 3))
    vel *= (rng.uniform(1, 12, n) / np.linalg.norm(vel, axis=1))[:, None]   # a wide speed range
    spin = rng.normal(size=(n, 3)) * 80
    return pos, vel, spin


def _table(model, rng, n, target):
    pos, vel, spin = _incoming(rng, n)
    skill = rng.integers(0, len(SKILL_REGISTRY), n)
    outcome, landing, speed, topspin = model.sample(pos, vel, spin, skill, target, rng)
    return dict(pos=pos, vel=vel, spin=spin, skill=skill, target=target, outcome=outcome, landing=landing,
                speed=speed, topspin=topspin)


def test_fit_recovers_known_parameters():
    rng = np.random.default_rng(0)
    true = _known()
    n = 30000
    # success: targets over the whole half, so the edge margin varies
    wide = np.stack([rng.uniform(0.02, 1.35, n), rng.uniform(-0.74, 0.74, n)], 1)
    fit = stroke_model.StrokeModel.fit(_table(true, rng, n, wide))
    # the height and its square are nearly collinear over 0.1-0.5 m: check the probabilities they
    # give on fresh balls, and the weights of the well-spread features
    pos, vel, spin = _incoming(rng, 5000)
    skill, target = rng.integers(0, len(SKILL_REGISTRY), 5000), wide[:5000]
    gap = np.abs(fit.success_prob(pos, vel, spin, skill, target) - true.success_prob(pos, vel, spin, skill, target))
    assert gap.mean() < 0.015 and gap.max() < 0.08
    assert np.abs(fit.w_success - true.w_success)[:, [1, 2, 4]].max() < 0.5
    assert np.abs(fit.fail_probs - true.fail_probs).max() < 0.05
    # spread: targets well inside the half, so the landing clip never binds
    inner = np.stack([rng.uniform(0.4, 1.0, n), rng.uniform(-0.4, 0.4, n)], 1)
    fit = stroke_model.StrokeModel.fit(_table(true, rng, n, inner))
    assert np.abs(fit.var_coef - true.var_coef).max() < 0.006
    assert np.abs(fit.speed_coef - true.speed_coef).max() < 0.2
    assert np.abs(fit.speed_sd - true.speed_sd).max() < 0.05
    assert np.abs(fit.spin_mean - true.spin_mean).max() < 1.0


def test_save_load_round_trip(tmp_path):
    m = _known()
    m.save(tmp_path / "sm.json")
    back = stroke_model.StrokeModel.load(tmp_path / "sm.json")
    assert np.allclose(back.w_success, m.w_success) and back.source == "prior"


def test_prior_the_net_and_the_table_decide():
    rng = np.random.default_rng(1)
    pos, vel, spin, _ = stroke_model.incoming_contacts(rng, 200)
    easy = np.tile([0.8, 0.0], (200, 1))
    out, land, _, _ = stroke_model.prior_strokes(pos, vel, spin, np.full(200, 1), easy, rng)   # push to the middle
    assert np.mean(out == stroke_model.SUCCESS) > 0.8
    ok = out == stroke_model.SUCCESS
    assert np.all(land[ok, 0] > 0) and np.abs(land[ok] - easy[ok]).mean() < 0.3
    long = np.tile([1.6, 0.0], (200, 1))                                          # beyond the end line
    out, _, _, _ = stroke_model.prior_strokes(pos, vel, spin, np.full(200, 0), long, rng)
    assert np.mean(out == stroke_model.OUT) > 0.6


def test_match_rules_and_records():
    rng = np.random.default_rng(2)
    model = _known()
    res = match.Match(model).play((opponents.RandomOpponent(), opponents.RulePlayer()), 200, rng)
    rec = res.records
    assert np.all(res.winner >= 0)
    for r in range(200):
        mine = rec["rally"] == r
        assert mine.sum() == res.returns[r] + 1                 # every stroke but the last was returned
        last = np.flatnonzero(mine)[-1]
        assert rec["outcome"][last] != stroke_model.SUCCESS
        assert res.winner[r] == 1 - rec["player"][last]        # the failing striker loses
        # strokes alternate, starting with the server's receiver
        assert np.all(np.diff(rec["player"][mine]) != 0) and rec["player"][mine][0] == 1 - res.server[r]
    assert np.all(rec["o"][:, 0] < 0)                           # own root at x < 0: own frame
    # swapping the seats swaps the result
    won_a, n_a = res.wins(0)
    swapped = match.Match(model).play((opponents.RulePlayer(), opponents.RandomOpponent()), 200, rng)
    won_b, n_b = swapped.wins(1)
    assert abs(won_a / n_a - won_b / n_b) < 0.15


def test_a_skill_without_successes_borrows_landing_speed_and_spin_from_the_fallback(tmp_path):
    rng = np.random.default_rng(3)
    table = stroke_model.prior_rollouts(600, rng)
    prior = stroke_model.StrokeModel.fit(table)
    smash = table["skill"] == 2
    table["outcome"][smash] = stroke_model.MISS
    for k in ("landing", "speed", "topspin"):
        table[k][smash] = np.nan
    with pytest.raises(ValueError, match="forehand_smash"):
        stroke_model.StrokeModel.fit(table, source="physics")
    m = stroke_model.StrokeModel.fit(table, source="physics", fallback=prior)
    assert m.borrowed == ("forehand_smash",)
    assert np.array_equal(m.speed_coef[2], prior.speed_coef[2]) and m.spin_mean[2] == prior.spin_mean[2]
    # its success probability is still fitted on the table: near zero
    f = table["pos"][:50], table["vel"][:50], table["spin"][:50]
    assert m.success_prob(*f, np.full(50, 2), table["target"][:50]).max() < 0.05
    m.save(tmp_path / "m.json")
    back = stroke_model.StrokeModel.load(tmp_path / "m.json")
    assert back.borrowed == ("forehand_smash",) and back.source == "physics"


def test_fit_quality_on_held_out_rollouts_of_the_prior():
    """Fitted on prior rollouts, the model predicts held-out prior rollouts: success within a few points."""
    rng = np.random.default_rng(7)
    table = stroke_model.prior_rollouts(3000, rng)
    fit_part, held = stroke_model.split_table(table, 0.3, rng)
    assert len(held["skill"]) == 900 and len(fit_part["skill"]) == 2100
    assert np.bincount(held["skill"]).min() >= 150      # every skill on both sides
    model = stroke_model.StrokeModel.fit(fit_part)
    q = stroke_model.fit_quality(model, held)
    assert q["all"]["strokes"] == 900
    assert abs(q["all"]["gap_points"]) < 4.0
    for name, row in q["per_skill"].items():
        assert abs(row["gap_points"]) < 10.0, name
        assert abs(row["speed_pred"] - row["speed_sim"]) < 0.5, name
        assert all(0.5 < p / s < 2.0 for p, s in zip(row["landing_rms_pred"], row["landing_rms_sim"])), name
    # a model that predicts otherwise shows it: everything fails
    wrong = stroke_model.StrokeModel.fit(fit_part)
    wrong.w_success[:, 0] = -40.0
    assert stroke_model.fit_quality(wrong, held)["all"]["gap_points"] < -40


def test_the_logit_sd_is_large_where_the_rollouts_held_few_strokes():
    rng = np.random.default_rng(3)
    true = _known()
    n = 6000
    target = np.stack([rng.uniform(0.1, 1.25, n), rng.uniform(-0.6, 0.6, n)], 1)
    table = _table(true, rng, n, target)
    # skill 1 keeps 60 rows of its ~1200: its weights are far less certain
    keep = (table["skill"] != 1) | (np.cumsum(table["skill"] == 1) <= 60)
    fit = stroke_model.StrokeModel.fit({k: v[keep] for k, v in table.items()})
    pos, vel, spin = _incoming(rng, 2000)
    tgt = target[:2000]
    sd = {k: fit.success_logit_sd(pos, vel, spin, np.full(2000, k), tgt) for k in (0, 1)}
    assert np.median(sd[1]) > 3 * np.median(sd[0]) and np.median(sd[0]) < 0.3


def test_the_covariance_is_saved_and_a_model_without_it_still_loads(tmp_path):
    import json

    rng = np.random.default_rng(1)
    n = 3000
    fit = stroke_model.StrokeModel.fit(_table(_known(), rng, n, np.stack([rng.uniform(0.1, 1.2, n),
                                                                           rng.uniform(-0.6, 0.6, n)], 1)))
    fit.save(tmp_path / "sm.json")
    back = stroke_model.StrokeModel.load(tmp_path / "sm.json")
    np.testing.assert_allclose(back.w_cov, fit.w_cov)
    d = json.loads((tmp_path / "sm.json").read_text())
    del d["w_cov"]
    (tmp_path / "old.json").write_text(json.dumps(d))
    old = stroke_model.StrokeModel.load(tmp_path / "old.json")
    assert old.w_cov is None
    pos, vel, spin = _incoming(rng, 5)
    np.testing.assert_allclose(old.success_prob(pos, vel, spin, np.zeros(5, int), np.full((5, 2), 0.6)),
                               fit.success_prob(pos, vel, spin, np.zeros(5, int), np.full((5, 2), 0.6)))
    with pytest.raises(ValueError, match="refit"):
        old.success_logit_sd(pos, vel, spin, np.zeros(5, int), np.full((5, 2), 0.6))


def test_a_row_with_an_unknown_ball_is_refused_by_the_fit():
    rng = np.random.default_rng(2)
    n = 600
    table = _table(_known(), rng, n, np.stack([rng.uniform(0.1, 1.2, n), rng.uniform(-0.6, 0.6, n)], 1))
    table["vel"][7, 1] = np.nan
    with pytest.raises(ValueError, match="1 row"):
        stroke_model.StrokeModel.fit(table)
