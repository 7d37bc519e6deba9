"""eval-skills: the rally harness (returns, caps, landing error) with a stand-in controller
that returns every ball onto a known spot, motion metrics with controllers that replay
the right or the wrong skill's reference motion, the report files, missing rows, bad
inputs; and the real SkillController on a tiny train-skills output."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from data_schemas import base, eval_cases, eval_report
from data_schemas.skills import SKILLS
from training.skills import discriminators
from training.skills import eval as eval_skills
from training.skills import motions as reference_motions
from world import ball
from world import ballistics
from world import launch
from world.referee import AGENT, BOUNCED, NONE, OPP, OUTGOING

REPO = Path(__file__).resolve().parents[1]
TWO = ("forehand_drive", "backhand_push")
HC = eval_skills.HarnessConfig(episodes=4, num_envs=4, max_hits=3, nthread=1)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return reference_motions.synthetic_library(tmp_path_factory.mktemp("lib"), skills=TWO, motions_per_skill=1, n_frames=30)


@pytest.fixture(scope="module")
def skills_dir(tmp_path_factory, library):
    """held_out D_tests of the two skills, and one policy file for the folder check
    (the stand-in controllers do not read it)."""
    out = tmp_path_factory.mktemp("skills")
    discriminators.train_all(reference_motions.MotionSet.load(library), out / "held_out", discriminators.HeldOutConfig(hidden=(32,), steps=60, batch=64,
                                                                                lr=3e-3), seed=0)
    (out / "imitation" / "forehand_drive").mkdir(parents=True)
    (out / "imitation" / "forehand_drive" / "final.json").write_text("{}\n")
    return out


@pytest.fixture(scope="module")
def cases_path(tmp_path_factory):
    """Six evaluation cases from the launch distribution; half stored as seen from the
    other end (side +1), which the launcher mirrors back."""
    rng = np.random.default_rng(4)
    params = ball.BallParams()
    pos, vel, spin = launch.LaunchDistribution().sample(rng, 6, params)
    land = ballistics.first_bounce(pos, vel, spin, params, dt=1 / 30, steps=45).pos   # as the launcher aims
    flip = np.arange(6) % 2 == 1
    m = lambda a: np.where(flip[:, None], launch.mirror(a), a)  # noqa: E731
    land = m(land)
    arrays = {"ball_pos": m(pos), "ball_vel": m(vel), "ball_spin": m(spin), "spin_known": np.ones(6, bool),
              "landing_point": land[:, :2], "side": np.where(flip, 1, -1), "player": flip.astype(int),
              "residual_net": np.zeros(6), "residual_land": np.zeros(6), "rally_id": np.arange(6),
              "shot_index": np.ones(6, int)}   # no serves
    path = tmp_path_factory.mktemp("cases") / "eval_cases.json"
    eval_cases.save(path, {"n": 6, "sources": ["synthetic"], "physics": {"aerodynamics": True},
                           "max_residual_m": 0.05, "rejected": []}, arrays)
    return path


class Returner:
    """Stand-in that 'returns' each ball once it has bounced on the agent's half: the
    ball is put at rest 3 cm above target + (offset, 0) and the referee told the agent
    hit it, so it lands there. ``returns`` balls per episode, then it lets them go."""

    skills = TWO
    mode = "et"

    def __init__(self, env, offset=0.1, returns=99):
        self.env, self.offset, self.returns = env, offset, returns
        self.done = np.zeros(env.n, int)

    def reset(self, ids):
        self.done[np.asarray(ids)] = 0

    def act(self, obs, skill, target_xy):
        ref, t = self.env.referee, target_xy.numpy()
        ids = np.flatnonzero((ref.striker == OPP) & (ref.phase == BOUNCED) & (ref.winner == NONE)
                             & (self.done < self.returns))
        if ids.size:
            pos = np.stack([t[ids, 0] + self.offset, t[ids, 1], np.full(ids.size, ball.RADIUS + 0.03)], 1)
            self.env.ball.set(pos, np.zeros_like(pos), np.zeros_like(pos), ids)
            ref.striker[ids], ref.phase[ids] = AGENT, OUTGOING
            self.done[ids] += 1
        from world import humanoid
        return torch.as_tensor(np.tile(humanoid.DEFAULT_POSE, (obs.s.shape[0], 1)), dtype=torch.float32)


class Replay:
    """Stand-in that tracks a reference motion's joint angles (the commanded skill's,
    or with ``swap`` the other skill's), each world from its own start frame."""

    def __init__(self, motions, skills=TWO, swap=False, phases=None, mode="imitation"):
        self.skills, self.mode = skills, mode
        self.q = {m.skill: torch.tensor(m.dof_pos, dtype=torch.float32) for m in motions.motions}
        self.swap, self.phases = swap, phases
        self.t = np.zeros(64, int)

    def reset(self, ids):
        ids = np.asarray(ids)
        self.t[ids] = 0 if self.phases is None else self.phases[ids]

    def act(self, obs, skill, target_xy):
        out = torch.empty(skill.shape[0], 31)
        for i, k in enumerate(skill.tolist()):
            name = SKILLS[k]
            if self.swap:
                name = self.skills[1 - self.skills.index(name)]
            out[i] = self.q[name][self.t[i] % len(self.q[name])]
        self.t[:len(out)] += 1
        return out


def _run(ctrl_fn, source, hc=HC):
    env = eval_skills.make_env(hc)
    return eval_skills.run_rallies(ctrl_fn(env), list(TWO), source, eval_skills.Plan(hc, 0), hc, env)


def test_returns_are_counted_capped_and_measured(cases_path):
    src = eval_skills.case_launches(cases_path, HC)
    res = _run(lambda env: Returner(env, offset=0.1), src)
    # Every ball returned: each episode stops at the cap, every landing 0.1 m from its target.
    assert res.hits.tolist() == [3, 3, 3, 3] and res.reasons == {"cap": 4}
    assert len(res.errors) == 12 and np.allclose(res.errors, 0.1, atol=1e-6)
    assert res.balls == 12
    m = eval_skills.rally_metrics(res)
    assert m["avg_hits"]["value"] == 3.0 and m["avg_error_m"]["value"] == pytest.approx(0.1, abs=1e-6)
    # One return per episode: the second ball ends each episode with a referee loss.
    res = _run(lambda env: Returner(env, offset=0.2, returns=1), src)
    assert res.hits.tolist() == [1, 1, 1, 1] and "cap" not in res.reasons and sum(res.reasons.values()) == 4
    assert np.allclose(res.errors, 0.2, atol=1e-6) and res.balls == 8


def test_eval_cases_are_played_mirrored(cases_path):
    src = eval_skills.case_launches(cases_path, HC)
    a = eval_cases.load(cases_path).arrays
    pos, vel, _ = src.states(np.arange(4), np.zeros(4, int))
    assert (pos[:, 0] > 0).all() and (vel[:, 0] < 0).all()          # every case comes at the agent
    assert np.allclose(pos[1], launch.mirror(a["ball_pos"][1])) and np.allclose(pos[0], a["ball_pos"][0])
    # shot_index 0 = the first shot of a rally = a serve.
    a2 = dict(a, shot_index=np.array([0, 1, 0, 1, 1, 1]))
    art = eval_cases.load(cases_path)
    path2 = cases_path.parent / "serves.json"
    eval_cases.save(path2, art.meta, a2)
    assert eval_skills.case_launches(path2, HC).serve.tolist() == [True, False, True, False, False, False]
    # Episode e's k-th ball is entry (e + k * stride) % n: 4 episodes of 4 balls wrap round
    # the 6 cases, so the stride is 5 (4 shares a factor with 6).
    assert src.stride == 5
    assert np.allclose(src.states(np.array([1]), np.array([1]))[0][0], src.pos[(1 + 1 * 5) % 6])


class Still:
    """Stand-in that holds the default pose."""

    skills, mode = TWO, "et"

    def reset(self, ids):
        pass

    def act(self, obs, skill, target_xy):
        from world import humanoid
        return torch.as_tensor(np.tile(humanoid.DEFAULT_POSE, (obs.s.shape[0], 1)), dtype=torch.float32)


def test_serves_are_refereed_as_serves(cases_path):
    """A ball flagged as a serve must bounce on the server's half first: a launch that
    goes straight to the agent's half is then the server's fault."""
    src = eval_skills.case_launches(cases_path, HC)
    assert not src.serve.any()                     # shot_index 1: no serves
    plain = _run(lambda env: Still(), src)
    assert not any(r.startswith("opponent fault") for r in plain.reasons) and plain.hits.sum() == 0
    served = eval_skills.Launches("served", src.pos, src.vel, src.spin, HC.episodes, serve=np.ones(len(src), bool))
    res = _run(lambda env: Still(), served)
    assert res.reasons == {"opponent fault (no own-side bounce)": 4} and res.hits.sum() == 0


def test_a_rally_goes_through_the_cases_when_the_episodes_wrap_round_them():
    """8 cases, 16 episodes of up to 11 balls: the old stride (16, a multiple of 8) gave
    every ball of an episode the same case; now each episode meets all 8 in its first 8
    balls. A source holding every (episode, ball) keeps one entry each."""
    n, E, balls = 8, 16, 11
    pos, vel, spin = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    cases = eval_skills.Launches("cases", pos, vel, spin, E, balls=balls)
    k = np.arange(balls)
    for e in range(E):
        seen = cases.index(np.full(balls, e), k)
        assert len(set(seen[:n].tolist())) == n
        assert seen[0] == e % n                      # episodes start where they did
    m = E * balls
    plenty = eval_skills.Launches("random", np.zeros((m, 3)), np.zeros((m, 3)), np.zeros((m, 3)), E, balls=balls)
    ek = [(e, j) for e in range(E) for j in range(balls)]
    idx = plenty.index(np.array([e for e, _ in ek]), np.array([j for _, j in ek]))
    assert sorted(idx.tolist()) == list(range(m))  # every (episode, ball) its own launch, as before
    assert plenty.stride == E


def test_motion_metrics_tell_the_commanded_skill(library, skills_dir):
    motions = reference_motions.MotionSet.load(library)
    judges = eval_skills.load_judges(skills_dir)
    hc = eval_skills.HarnessConfig(episodes=6, num_envs=6, max_hits=2, nthread=1)
    src = eval_skills.random_launches(hc, 0)
    right = eval_skills.motion_metrics(_run(lambda env: Replay(motions), src, hc).strokes, judges, hc)
    wrong = eval_skills.motion_metrics(_run(lambda env: Replay(motions, swap=True), src, hc).strokes, judges, hc)
    assert right["strokes"] == wrong["strokes"] >= 6
    assert right["skill_accuracy"]["value"] >= 0.8 and wrong["skill_accuracy"]["value"] <= 0.2
    assert right["discriminator_score"]["value"] > 1.5 * wrong["discriminator_score"]["value"]
    # Diversity: worlds starting the motion at spread-out frames differ more than in step.
    phases = np.random.default_rng(0).integers(0, 30, 64)
    spread = eval_skills.motion_metrics(_run(lambda env: Replay(motions, phases=phases), src, hc).strokes, judges, hc)
    assert spread["diversity_score"]["value"] > 1.5 * right["diversity_score"]["value"]


def test_evaluate_writes_report_with_missing_rows(library, skills_dir, cases_path, tmp_path):
    motions = reference_motions.MotionSet.load(library)

    def loader(folder, mode):
        if mode == "et":
            return Replay(motions, mode="et")
        raise FileNotFoundError(f"{folder}/ball_control: no {mode} checkpoints")

    out = tmp_path / "report"
    metrics = eval_skills.evaluate(skills_dir, out, cases_path, HC, seed=0, rows=("ASE", "CASE", "ET", "Ours"),
                          loader=loader)
    art = eval_report.load(out / "eval_report.json")
    rows = {r["name"]: r for r in art.meta["rows"]}
    assert list(rows) == ["ASE", "CASE", "ET", "Ours"]
    assert art.meta["kind"] == "skills" and art.meta["produced_by"] == "physics"
    assert art.meta["reference"] == eval_report.paper_reference("skills")
    for name in ("ASE", "CASE", "Ours"):   # missing: reported, never filled in
        assert all(v is None for v in rows[name]["values"].values()), name
        assert f"{name}: missing" in art.meta["notes"]
    et = rows["ET"]["values"]
    assert et["avg_hits"] == 0.0 and et["avg_hits_random"] == 0.0 and et["avg_error_m"] is None
    assert 0 <= et["skill_accuracy"] <= 1 and et["discriminator_score"] > 0 and et["diversity_score"] > 0
    assert et["discriminator_score"] == pytest.approx(metrics["rows"]["ET"]["motion"]["discriminator_score"]["value"])
    assert metrics["rows"]["ET"]["rallies"]["cases"]["episodes"] == 4
    assert set(metrics["missing"]) == {"ASE", "CASE", "Ours"}
    md = (out / "report.md").read_text()
    assert "| CASE | missing | 2.28 |" in md and "| ET |" in md
    assert (out / "skills.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((out / "metrics.json").read_text())["seed"] == 0
    assert not [p for p in out.iterdir() if base.is_temp_name(p.name)]
    # Same seed, same figures.
    again = eval_skills.evaluate(skills_dir, tmp_path / "again", cases_path, HC, seed=0, rows=("ET",), loader=loader)
    for key in ("motion",):
        assert again["rows"]["ET"][key] == metrics["rows"]["ET"][key]
    assert again["rows"]["ET"]["rallies"]["cases"]["end_reasons"] == metrics["rows"]["ET"]["rallies"]["cases"][
        "end_reasons"]


def test_bad_inputs(skills_dir, cases_path, tmp_path, capsys):
    def loader(folder, mode):
        raise FileNotFoundError(f"{folder}: nothing for {mode}")

    with pytest.raises(eval_skills.EvalError, match="no such folder"):
        eval_skills.evaluate(tmp_path / "nope", tmp_path / "o")
    empty = tmp_path / "empty"
    (empty / "held_out").mkdir(parents=True)
    with pytest.raises(eval_skills.EvalError, match="no policy checkpoints"):
        eval_skills.evaluate(empty, tmp_path / "o")
    with pytest.raises(eval_skills.EvalError, match="unknown rows"):
        eval_skills.evaluate(skills_dir, tmp_path / "o", rows=("Best",))
    with pytest.raises(eval_skills.EvalError, match="no row could be evaluated: ASE: checkpoints missing"):
        eval_skills.evaluate(skills_dir, tmp_path / "o", None, HC, rows=("ASE",), loader=loader)
    assert not (tmp_path / "o").exists()                     # nothing half-written
    with pytest.raises(eval_skills.EvalError, match="evaluation cases not found"):
        eval_skills.case_launches(tmp_path / "none.json", HC)
    bad = tmp_path / "bad_cases.json"
    bad.write_text(cases_path.read_text()[:40])               # truncated JSON
    with pytest.raises(eval_skills.EvalError, match="bad_cases.json"):
        eval_skills.case_launches(bad, HC)
    zero = tmp_path / "zero.json"
    eval_cases.save(zero, {"n": 0, "sources": ["x"], "physics": {"aerodynamics": True}, "max_residual_m": 0.05,
                           "rejected": []}, {k: v[:0] for k, v in eval_cases.load(cases_path).arrays.items()})
    with pytest.raises(eval_skills.EvalError, match="holds no evaluation cases"):
        eval_skills.case_launches(zero, HC)
    # A corrupt held-out discriminator: one line naming it.
    broken = tmp_path / "broken"
    (broken / "held_out").mkdir(parents=True)
    (broken / "imitation" / "x").mkdir(parents=True)
    (broken / "imitation" / "x" / "final.json").write_text("{}")
    (broken / "held_out" / "d_test_forehand_drive.json").write_text('{"schema": ')
    with pytest.raises(eval_skills.EvalError, match="d_test_forehand_drive.json"):
        eval_skills.evaluate(broken, tmp_path / "o2", rows=("ET",), loader=loader)
    # The CLI: one line on stderr, exit 2.
    assert eval_skills.main(["--skills", str(tmp_path / "nope"), "--no-cases", "--out", str(tmp_path / "o3"), "-q"]) == 2
    assert "error:" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        eval_skills.main(["--episodes", "0"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        eval_skills.main(["--help"])
    assert e.value.code == 0


def test_real_controller_on_a_tiny_train_skills_run(library, tmp_path):
    """SkillController on a real (1-update) imitation run: the Imitation row is measured;
    ET and Ours have no ball control / mixer and are reported missing."""
    from training.skills import train as train_skills
    cfg = yaml.safe_load((REPO / "configs" / "skills_tiny.yaml").read_text())
    cfg["env"].update(num_envs=4, nthread=1)
    cfg["held_out"]["steps"] = 30
    cfg["imitation"].update(policies=["forehand_drive", "backhand_push"], updates=1, eval_steps=0)
    cfg["imitation"]["ppo"].update(horizon=8, minibatch_size=32)
    for key in ("ball_control", "mixer"):
        cfg.pop(key, None)
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "skills"
    assert train_skills.main(["--config", str(tmp_path / "cfg.yaml"), "--motions", str(library),
                              "--out", str(out)]) == 0
    rc = eval_skills.main(["--skills", str(out), "--no-cases", "--rows", "Imitation,ET,Ours", "--episodes", "3",
                  "--num-envs", "3", "--max-hits", "2", "--out", str(tmp_path / "rep"), "-q"])
    assert rc == 0
    art = eval_report.load(tmp_path / "rep" / "eval_report.json")
    rows = {r["name"]: r["values"] for r in art.meta["rows"]}
    assert rows["Imitation"]["avg_hits_random"] is not None and rows["Imitation"]["discriminator_score"] is not None
    assert math.isfinite(rows["Imitation"]["discriminator_score"])
    assert all(v is None for v in rows["ET"].values()) and all(v is None for v in rows["Ours"].values())
    assert "ET: missing" in art.meta["notes"] and "Ours: missing" in art.meta["notes"]
