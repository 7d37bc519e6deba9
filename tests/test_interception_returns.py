"""The planner's net margin: a forehand drive that, planned 0.15 m over the net, came down
on the player's own half is returned legally with the forehand drive's margin (0.35 m); and
bench_players' classification of the interception player's misses."""
import numpy as np
import torch

from data_schemas.skills import SKILLS
from training.skills import eval as skills_eval
from training.skills.interception import planner
from training.skills.interception.controller import InterceptionController, StrokeTiming
from world import launch
from world.referee import AGENT, BOUNCED, OPP, REASONS


FOUND_TIMING = StrokeTiming(takeback_speed=float("inf"))


def _return(env, ball, aim, skill="forehand_drive"):
    """One ball, full physics, until the return's bounce or the referee's decision:
    (hit, legally returned, the referee's reason when the point was lost)."""
    # the world's start and the unlimited take-back, where it was found (with the take-back at
    # its speed, docs/results "Ninth session", the 0.15 m margin returns this ball too)
    ctrl = InterceptionController(ready_place=(0.0, 0.0), timing=FOUND_TIMING).bind(env)
    env.reset(None, ball_state=ball)
    ctrl.reset([0])
    env.set_targets(0, aim)
    ref = env.referee
    command, target = torch.tensor([SKILLS.index(skill)]), torch.as_tensor(aim, dtype=torch.float32)
    hit = False
    for _ in range(75):      # 2.5 s
        result = env.step(ctrl.act(env.observe()[0], command, target))
        hit |= bool(result.events["paddle"].numpy()[0] == AGENT)
        if ref.striker[0] == AGENT and ref.phase[0] == BOUNCED and ref.winner[0] != OPP:
            return hit, True, ""
        if result.done.numpy()[0]:
            break
    return hit, False, REASONS[ref.reason[0]] if ref.winner[0] == OPP else "no decision"


def test_a_drive_once_returned_onto_its_own_half_now_lands_on_the_far_half(monkeypatch):
    """Launch 4 of bench_players' seed-0 draw (48 launches, the forehand drive's targets)."""
    hc = skills_eval.HarnessConfig(episodes=1, num_envs=1, nthread=1)
    env = skills_eval.make_env(hc)
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng([0, 2]), 48, env.ball.params)
    targets_rng = np.random.default_rng([0, 3, SKILLS.index("forehand_drive")])
    aims = np.stack([targets_rng.uniform(*hc.target_x, 48), targets_rng.uniform(*hc.target_y, 48)], -1)
    ball, aim = (pos[4:5], vel[4:5], spin[4:5]), aims[4:5]
    assert planner.net_margin(["forehand_drive", "forehand_push", "backhand_drive"]).tolist() == [0.35, 0.15, 0.15]
    now = _return(env, ball, aim)
    monkeypatch.setattr(planner, "NET_MARGIN", {})
    before = _return(env, ball, aim)
    assert before == (True, False, "own side")
    assert now == (True, True, "")


def test_bench_players_sorts_the_interception_player_s_misses():
    """Five launches of bench_players' seed-0 draw, classified as the bench prints them:
    two met, one short ball (it bounces twice on the table), one out of reach to the
    left of the pelvis and one to the right."""
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "bench_players", Path(__file__).resolve().parents[1] / "bench" / "bench_players.py")
    bench_players = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_players)
    hc = skills_eval.HarnessConfig(episodes=5, num_envs=5, nthread=1)
    env = skills_eval.make_env(hc)
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng([0, 2]), 48, env.ball.params)
    targets_rng = np.random.default_rng([0, 3, SKILLS.index("forehand_drive")])   # the bench's targets
    aims = np.stack([targets_rng.uniform(*hc.target_x, 48), targets_rng.uniform(*hc.target_y, 48)], -1)
    pick = [0, 1, 2, 3, 24]
    src = skills_eval.Launches("five", pos[pick], vel[pick], spin[pick], 5)
    # at the world's start (the ready place moves these balls' contacts), upright (leaning in,
    # the eleventh session's player meets launch 24 too)
    upright = InterceptionController(ready_place=(0.0, 0.0), timing=StrokeTiming(reach_in_from=float("inf")))
    counts = bench_players.single_balls(upright, "forehand_drive", src, hc, env,
                                        np.random.default_rng(0), targets=aims[pick])
    assert counts["per_ball"]["hit"] == [False, True, True, False, False]
    assert counts["per_ball"]["miss"] == ["out of reach, left of the pelvis", "", "", "bounces twice on the table",
                                          "out of reach, right of the pelvis"]
    assert counts["misses"]["bounces twice on the table"] == counts["bounce_twice_alone"] == 1
    assert counts["per_ball"]["short"] == [False, False, False, True, False]
    assert counts["without_short_balls"] == {"balls": 4, "paddle_hits": 2,
                                             "legal_returns": counts["legal_returns"]}
    left, right = counts["miss_contacts_m"]["out of reach, left of the pelvis"], \
        counts["miss_contacts_m"]["out of reach, right of the pelvis"]
    assert left[0][1] > 0.2 and right[0][1] < -0.6       # the frozen contacts, pelvis frame
    residual = counts["per_ball"]["reach_residual_m"]
    # the short ball: planned before its second bounce, far out of reach (with the planner's
    # floor over the table, higher and nearer: 0.35 m short, was over 0.5)
    assert residual[3] > 0.3
    assert residual[1] < bench_players.REACHED and residual[2] < bench_players.REACHED   # the met ones in reach
    assert residual[0] > bench_players.REACHED and residual[4] > 0.1
