"""Strategy in the full physics (training.strategy.physics) with stand-in controllers."""
import numpy as np
import torch

from data_schemas.skills import SKILLS
from world import ball, humanoid
from world.env import EnvConfig
from world.referee import AGENT, OPP
from training.strategy import iterate, opponents, physics
from training.strategy import stroke_model


class HoldController:
    """Keeps the default pose: never reaches the ball."""

    def __init__(self):
        self.resets = 0

    def reset(self, ids):
        self.resets += 1

    def act(self, obs, skill, target_xy, deterministic=True):
        assert skill.shape == (obs.s.shape[0],) and target_xy.shape == (obs.s.shape[0], 2)
        return torch.tensor(humanoid.DEFAULT_POSE, dtype=torch.float32).repeat(obs.s.shape[0], 1)


class Recorder(opponents.RandomOpponent):
    def __init__(self):
        super().__init__()
        self.seen = []

    def act(self, o, rng):
        self.seen.append(o.copy())
        return super().act(o, rng)


ENV = EnvConfig(num_envs=4, nthread=1, launch_pool=8)


def test_points_against_a_player_that_never_moves_go_to_the_server():
    agent, opp = Recorder(), Recorder()
    game = physics.PhysicsMatch((HoldController(), HoldController()), ENV, max_time=4.0)
    res = game.play((agent, opp), 6, np.random.default_rng(0))
    assert res.server.tolist() == [AGENT, OPP] * 3
    # the serve lands on the receiver's half, the receiver stands still: the server wins every point
    assert res.winner.tolist() == res.server.tolist()
    assert res.returns.tolist() == [0] * 6
    r = res.records
    assert len(r["rally"]) == 6 and sorted(r["rally"].tolist()) == list(range(6))
    assert (r["player"] == 1 - res.server[r["rally"]]).all()       # one stroke each: the receiver's
    assert (r["outcome"] == stroke_model.MISS).all() and (r["stroke"] == 0).all()
    assert r["o"].shape == (6, 18) and r["c"].shape == (6, 7)
    # every player sees itself at x < 0 and the incoming ball coming towards it
    o = r["o"]
    assert (o[:, 0] < -1.0).all() and (o[:, 6] > 1.0).all()
    assert (o[:, 15] < 0).all()
    assert sum(len(s) for s in agent.seen) == 3 and sum(len(s) for s in opp.seen) == 3


def test_the_iteration_runs_on_physics_matches():
    game = physics.PhysicsMatch((HoldController(), HoldController()), ENV, max_time=3.0)
    res = game.play((opponents.RandomOpponent(), opponents.RandomOpponent()), 4, np.random.default_rng(1))
    keep = iterate.keep_mask(res.records, res.winner, "competition")
    # the agent keeps its strokes of the points it won: none here, it never returns
    assert keep.sum() == 0
    won, decided = res.wins(AGENT)
    assert (won, decided) == (2, 4)


def test_stroke_rollouts_of_a_player_that_never_moves_are_misses():
    table = physics.stroke_rollouts(HoldController(), 6, np.random.default_rng(2), ENV)
    assert set(table) == set(stroke_model.ROLLOUT_COLUMNS)
    assert all(len(v) == 6 for v in table.values())
    # a still blade can be in a ball's way (it then bounces off, out): misses nearly always
    assert (table["outcome"] == stroke_model.MISS).sum() >= 4 and (table["outcome"] != stroke_model.SUCCESS).all()
    assert np.isnan(table["landing"]).all() and np.isnan(table["speed"]).all()
    # the incoming ball at its closest approach to the blade: on the agent's side, moving towards it
    assert np.isfinite(table["pos"]).all() and (table["pos"][:, 0] < 0).all()
    assert (table["vel"][:, 0] < 0).all()
    assert ((table["target"][:, 0] >= 0) & (table["target"][:, 0] <= ball.HALF_L)).all()


def test_same_seed_same_match():
    game = physics.PhysicsMatch((HoldController(), HoldController()), ENV, max_time=2.0)
    a = game.play((opponents.RandomOpponent(), opponents.RandomOpponent()), 4, np.random.default_rng(5))
    b = game.play((opponents.RandomOpponent(), opponents.RandomOpponent()), 4, np.random.default_rng(5))
    assert np.array_equal(a.records["c"], b.records["c"]) and np.array_equal(a.records["o"], b.records["o"])


def test_match_video(tmp_path):
    import cv2

    from conftest import skip_unless_ci
    from training.strategy.match_video import render_match

    try:
        path, results = render_match((HoldController(), HoldController()),
                                     (opponents.RandomOpponent(), opponents.RandomOpponent()),
                                     tmp_path / "match.mp4", points=2, width=160, height=96, max_time=2.5)
    except Exception as exc:  # no GL here
        skip_unless_ci(f"no OpenGL backend: {exc}")
    assert path == tmp_path / "match.mp4" and [p.name for p in tmp_path.iterdir()] == ["match.mp4"]
    assert [w for w, _ in results] == [AGENT, OPP]     # the server wins against a still receiver
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    assert 2 * 10 <= n <= 2 * 76      # two points, each decided within its 2.5 s at 30 frames/s


def test_missing_skills_are_played_by_one_on_the_same_side():
    class Partial(HoldController):
        skills = ("forehand_drive", "backhand_push")

    m = physics.skill_map(Partial())
    assert [SKILLS[k] for k in m] == ["forehand_drive", "forehand_drive", "forehand_drive", "backhand_push",
                                        "backhand_push"]
    assert physics.skill_map(HoldController()).tolist() == list(range(5))


def test_train_on_physics_rollouts_and_evaluate_in_physics(tmp_path):
    """The same strategy harness end to end on (barely trained) physics skill controllers."""
    import json

    import yaml
    from test_skill_controllers import SK, _cfg

    from data_schemas import eval_report
    from training.skills import motions
    from training.skills import train as train_skills
    from training.strategy import eval as strategy_eval
    from training.strategy import train as strategy_train

    torch.set_num_threads(1)
    lib = motions.synthetic_library(tmp_path / "lib", skills=SK, motions_per_skill=1, n_frames=30)
    skills = tmp_path / "skills"
    assert train_skills.main(["--config", str(_cfg(tmp_path, 1, 1)), "--motions", str(lib), "--out", str(skills)]) == 0
    cfg = yaml.safe_load(open("configs/strategy_tiny.yaml"))
    cfg["stroke_model"].update(rollouts=600, physics_rollouts=56, num_envs=8, holdout=0.15)   # >= 8 fitted rows per skill
    cfg["demos"]["points"] = 40
    cfg["iterate"].update(iterations=1, points=40, modes=["competition"], opponents=["random"])
    cfg["ppo"].update(updates=1, points=40)
    cfg["cvae"].update(steps_init=20, steps_iter=10)
    path = tmp_path / "strategy.yaml"
    path.write_text(yaml.safe_dump(cfg))
    run = tmp_path / "run"
    assert strategy_train.main(["--config", str(path), "--out", str(run), "--skills", str(skills), "-q"]) == 0
    model = stroke_model.StrokeModel.load(run / "stroke_model.json")
    assert model.source == "physics"
    info = json.loads((run / "run.json").read_text())
    assert "physics skill controller rollouts" in info["produced_by"] and info["players"] == "ours"
    assert json.loads((run / "stroke_fit.json").read_text())["players"] == "ours"
    out = tmp_path / "eval"
    strategy_eval.evaluate(run, out, points=8, physics_skills=skills, num_envs=8)
    rep = eval_report.load(out / "eval_report_physics.json").meta
    assert rep["produced_by"] == "physics" and "FULL PHYSICS" in rep["notes"] and "players ours" in rep["notes"]
    assert [r["name"] for r in rep["rows"]] == ["iteration_0", "iteration_1", "PPO", "Ours_vs_PPO"]
    assert 0.0 <= rep["rows"][0]["values"]["win_rate_vs_random"] <= 1.0
    assert (out / "strategy_physics.md").is_file()
    # only the asked-for runs are played in physics; a run name that does not exist is refused
    strategy_eval.evaluate(run, tmp_path / "none", points=4, players="interception",
                           controllers=(HoldController(), HoldController()), num_envs=4,
                           physics_cells=["cooperation_vs_video"])
    rep = eval_report.load(tmp_path / "none" / "eval_report_physics.json").meta
    assert all(not r["values"] for r in rep["rows"]) and "cooperation_vs_video only" in rep["notes"]
    assert strategy_eval.main(["--run", str(run), "--out", str(tmp_path / "bad"), "--players", "interception",
                               "--physics-cells", "competition_vs_ppo", "-q"]) == 2
    assert not (tmp_path / "bad").exists()


def test_match_video_trained_players_need_a_skills_folder(tmp_path, capsys):
    from training.strategy import match_video

    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")
    code = match_video.main(["--run", str(run), "--players", "ours", "--out", str(tmp_path / "m.mp4")])
    assert code == 2 and "--skills" in capsys.readouterr().err
    assert not (tmp_path / "m.mp4").exists()


def test_physics_match_binds_planning_controllers():
    class Planner(HoldController):
        bound = None

        def bind(self, env):
            self.bound = env
            return self

    players = (Planner(), HoldController())
    game = physics.PhysicsMatch(players, EnvConfig(num_envs=2, launch_pool=4), max_time=1.0)
    assert players[0].bound is game.env


class BoundHold(HoldController):
    """A planning stand-in: must be bound to the world before it acts."""

    def __init__(self, player=AGENT):
        super().__init__()
        self.player, self.env = player, None

    def bind(self, env):
        self.env = env
        return self

    def act(self, obs, skill, target_xy, deterministic=True):
        assert self.env is not None, "act before bind"
        return super().act(obs, skill, target_xy, deterministic)


def test_stroke_rollouts_bind_planning_controllers():
    ctl = BoundHold()
    table = physics.stroke_rollouts(ctl, 4, np.random.default_rng(3), ENV)
    assert ctl.env is not None and ctl.env.n == ENV.num_envs and len(table["skill"]) == 4


def test_make_players():
    from training.skills.interception.controller import InterceptionController

    agent, opp = physics.make_players("interception")
    assert isinstance(agent, InterceptionController) and (agent.player, opp.player) == (AGENT, OPP)
    assert "interception" in physics.players_label("interception")
    for bad, words in ((("ours", None), "--skills"), (("nobody", None), "'nobody'")):
        try:
            physics.make_players(*bad)
        except ValueError as exc:
            assert words in str(exc) and "\n" not in str(exc)
        else:
            raise AssertionError(f"{bad} accepted")


def _tiny_strategy_config(tmp_path, **stroke):
    import yaml

    cfg = yaml.safe_load(open("configs/strategy_tiny.yaml"))
    cfg["stroke_model"].update(rollouts=600, physics_rollouts=56, num_envs=8, **stroke)
    cfg["demos"]["points"] = 40
    cfg["iterate"].update(iterations=1, points=40, modes=["competition"], opponents=["random"])
    cfg["ppo"].update(updates=1, points=40)
    cfg["cvae"].update(steps_init=20, steps_iter=10)
    path = tmp_path / "strategy.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_players_interception_plumbing(tmp_path, monkeypatch):
    """--players interception: the stroke model fitted on (stand-in) planned players' rollouts with no
    skills folder, held-out quality and the players in the provenance; eval plays both sides on them."""
    import json

    from data_schemas import eval_report
    from training.strategy import eval as strategy_eval
    from training.strategy import train as strategy_train

    made = []

    def stand_ins(players, skills=None, mode="ours", sides=(AGENT, OPP)):
        assert players == "interception" and skills is None
        made.extend(BoundHold(s) for s in sides)
        return made[-len(sides):]

    monkeypatch.setattr(physics, "make_players", stand_ins)
    torch.set_num_threads(1)
    run = tmp_path / "run"
    assert strategy_train.main(["--config", str(_tiny_strategy_config(tmp_path)), "--out", str(run),
                                "--players", "interception", "-q"]) == 0
    assert len(made) == 1 and made[0].env is not None          # one agent, bound to the rollout world
    info = json.loads((run / "run.json").read_text())
    assert info["players"] == "interception" and "interception" in info["produced_by"]
    assert info["config"]["stroke_model"]["players"] == "interception" and info["config"]["stroke_model"]["skills"] is None
    fit = json.loads((run / info["stroke_fit"]).read_text())
    assert (fit["rollouts"], fit["fitted_on"] + fit["held_out"]) == (56, 56) and fit["held_out"] == 15   # 3 of 11-12 per skill
    # a player that never returns: the simulated held-out success is 0 and the fit predicts about that
    assert fit["all"]["success_sim"] == 0.0 and fit["all"]["success_pred"] < 0.05
    assert sorted(fit["borrowed"]) == sorted(SKILLS)
    assert stroke_model.StrokeModel.load(run / "stroke_model.json").source == "physics"

    out = tmp_path / "eval"
    strategy_eval.evaluate(run, out, points=4, players="interception", num_envs=4,
                           controllers=[BoundHold(AGENT), BoundHold(OPP)])
    rep = eval_report.load(out / "eval_report_physics.json").meta
    assert rep["produced_by"] == "physics" and "players interception" in rep["notes"]
    assert any(s.startswith("players: interception") for s in rep["sources"])
    # still receivers: the server wins every point, servers alternate -> exactly half
    assert rep["rows"][0]["values"]["win_rate_vs_random"] == 0.5


def test_players_bad_input_is_one_line(tmp_path, capsys):
    from training.strategy import eval as strategy_eval
    from training.strategy import train as strategy_train

    cfg = _tiny_strategy_config(tmp_path)
    for argv, words in ((["--players", "ours"], "--players ours needs --skills"),
                        (["--players", "interception", "--skills", str(tmp_path)], "only for --players ours"),
                        (["--skills", str(tmp_path / "none")], "no such train-skills folder")):
        out = tmp_path / "run"
        assert strategy_train.main(["--config", str(cfg), "--out", str(out), *argv, "-q"]) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1 and not out.exists()
    # the same in a config: physics with players ours and no skills folder
    bad = _tiny_strategy_config(tmp_path, source="physics", players="ours")
    assert strategy_train.main(["--config", str(bad), "--out", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert "needs skills" in err and len(err.splitlines()) == 1
    run = tmp_path / "r"
    run.mkdir()
    (run / "run.json").write_text("{}")
    assert strategy_eval.main(["--run", str(run), "--out", str(tmp_path / "e"), "--players", "ours"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--players ours needs --physics-skills" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "e").exists()


def test_match_video_names_the_missing_strategy_of_a_mode(tmp_path, capsys):
    import json

    import yaml

    from training.strategy import match_video

    run = tmp_path / "run"
    run.mkdir()
    cfg = yaml.safe_load(open("configs/strategy_tiny.yaml"))
    cfg["iterate"]["modes"] = ["competition"]
    (run / "run.json").write_text(json.dumps({"config": cfg, "stroke_model": "stroke_model.json",
                                              "checkpoints": {"competition_vs_random_iter2": "c.json"}}))
    code = match_video.main(["--run", str(run), "--mode", "cooperation", "--opponent", "self",
                             "--out", str(tmp_path / "m.mp4")])
    err = capsys.readouterr().err
    # self-play plays our strategy trained against the video op on both sides
    assert code == 2 and "cooperation_vs_video_iter2" in err and "cooperation against video op" in err
    assert not (tmp_path / "m.mp4").exists()


def test_decision_obs_takes_the_ball_where_the_stroke_model_does():
    """The physics o of a launched ball is the stroke model's o of the same ball:
    the contact state of stroke_model.incoming_contacts, the kinematic stand
    point, the other player at home (the strategies are trained on that o)."""
    from world.launch import LaunchDistribution
    from training.strategy import match

    dist = LaunchDistribution()
    pos, vel, spin = dist.sample(np.random.default_rng(3), 12)
    c_pos, c_vel, _, _ = stroke_model.incoming_contacts(np.random.default_rng(3), 12, dist)
    env_o = np.random.default_rng(4).normal(size=(12, 18))
    o = physics.decision_obs(env_o, pos, vel, spin)
    assert np.allclose(o[:, 12:15], c_pos) and np.allclose(o[:, 15:18], c_vel)
    assert np.allclose(o[:, 3:6], c_pos)
    assert np.allclose(o[:, 0:2], c_pos[:, :2] - match.PADDLE_OFFSET[:2]) and np.allclose(o[:, 2], stroke_model.PELVIS_Z)
    assert np.allclose(o[:, 6:9], [2.0, 0.0, stroke_model.PELVIS_Z])
    assert np.allclose(o[:, 9:12], o[:, 6:9] - match.PADDLE_OFFSET * [1, 1, -1])
    # the contact is on the receiver's half, behind the bounce, the ball coming at it
    assert (o[:, 12] < 0).all() and (o[:, 12] > -ball.HALF_L - 0.35).all() and (o[:, 15] < 0).all()
    # and the stroke model's own matches build the same o for a serve's ball
    m = match.Match(stroke_model.StrokeModel.fit(stroke_model.prior_rollouts(400, np.random.default_rng(0))))
    rec = Recorder()
    m.play((rec, opponents.RandomOpponent()), 1, np.random.default_rng(5), first_server=OPP)
    seen = rec.seen[0][0]
    assert np.allclose(seen[6:12], o[0, 6:12], atol=1e-9)     # the other player at home, paddle at rest


def test_decision_obs_keeps_the_env_ball_of_a_ball_that_misses_the_table():
    env_o = np.arange(18.0)[None].repeat(2, 0)
    pos = np.array([[1.5, 0.0, 0.3], [1.5, 0.0, 0.3]])
    vel = np.array([[-6.0, 0.0, 1.0], [-12.0, 0.0, 3.0]])       # a ball that lands, one that flies long
    o = physics.decision_obs(env_o, pos, vel, np.zeros((2, 3)))
    assert not np.allclose(o[0, 12:18], env_o[0, 12:18])
    assert np.allclose(o[1, 12:18], env_o[1, 12:18]) and np.allclose(o[1, 0:6], env_o[1, 0:6])


def test_physics_players_see_the_predicted_contact():
    agent, opp = Recorder(), Recorder()
    game = physics.PhysicsMatch((HoldController(), HoldController()), ENV, max_time=4.0)
    res = game.play((agent, opp), 4, np.random.default_rng(0))
    o = res.records["o"]
    # the ball at the contact on the receiver's own half (the env's o has it at the server's end)
    assert (o[:, 12] < 0).all() and (o[:, 12] > -ball.HALF_L - 0.35).all()
    assert np.allclose(o[:, 3:6], o[:, 12:15])
    assert game.returns.tolist() == res.returns.tolist()      # the running count match_video writes on the frames


def test_pick_points_prefers_long_points_in_play_order():
    from training.strategy.match_video import pick_points

    assert pick_points([0, 6, 1, 7, 9], 2, 5) == [1, 3]          # the first two of at least 5
    assert pick_points([0, 6, 1, 3, 2], 3, 5) == [1, 3, 4]        # one reaches 5: the two longest others
    assert pick_points([2, 0, 2], 2, 5) == [0, 2]                 # ties: the earlier
    assert pick_points([1], 3, 5) == [0]                          # fewer tries than points: all of them


def test_a_point_replayed_from_its_random_state_is_the_same_point():
    """match_video renders the points it searched by replaying them from the
    random state before each: the same world must give the same point."""
    import copy

    from training.strategy.match_video import search_points

    game = physics.PhysicsMatch((HoldController(), HoldController()), ENV, max_time=2.5)
    strategies = (opponents.RandomOpponent(), opponents.RandomOpponent())
    rng = np.random.default_rng(11)
    game.play(strategies, 1, rng)
    state = copy.deepcopy(rng.bit_generator.state)
    first = game.play(strategies, 1, rng, first_server=OPP)
    rng.bit_generator.state = state
    again = game.play(strategies, 1, rng, first_server=OPP)
    assert np.array_equal(first.records["o"], again.records["o"]) and np.array_equal(first.records["c"], again.records["c"])
    assert first.winner.tolist() == again.winner.tolist()
    plan = search_points(game, strategies, np.random.default_rng(2), points=2, min_rounds=1, tries=3)
    # nobody returns against still players: three tries, the first two shown, servers alternating
    assert [server for server, _ in plan] == [AGENT, OPP] and all(isinstance(s, dict) for _, s in plan)


def test_match_video_bad_numbers_are_one_line(tmp_path, capsys):
    from training.strategy import match_video

    (tmp_path / "run.json").write_text("{}")
    assert match_video.main(["--run", str(tmp_path), "--out", str(tmp_path / "m.mp4"), "--tries", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--tries" in err and len(err.splitlines()) == 1 and not (tmp_path / "m.mp4").exists()
