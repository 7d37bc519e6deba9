"""The interception player: impact inversion, planner, paddle IK, controller."""
import numpy as np
import pytest
import torch

from data_schemas.skills import SKILLS
from training.skills.interception import planner
from training.skills.interception.controller import InterceptionController, hermite
from training.skills.interception.paddle_ik import PaddleIK
from world import ball, humanoid, launch, scene
from world.ball import paddle_impact


@pytest.fixture(scope="module")
def params():
    return ball.BallParams()


@pytest.fixture(scope="module")
def ik():
    return PaddleIK()


def test_invert_impact_round_trip(params):
    rng = np.random.default_rng(0)
    n = 32
    v_in = np.stack([rng.uniform(-8, -3, n), rng.uniform(-1, 1, n), rng.uniform(-2, 2, n)], 1)
    w_in = rng.normal(0, 60, (n, 3))
    v_out = np.stack([rng.uniform(4, 10, n), rng.uniform(-1.5, 1.5, n), rng.uniform(0.5, 3, n)], 1)
    normal, paddle_vel, v_model, _ = planner.invert_impact(v_in, w_in, v_out, params)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-9)
    again, _ = paddle_impact(v_in, w_in, paddle_vel, normal, params=params)
    np.testing.assert_allclose(again, v_model, atol=1e-9)
    # the model's own outgoing ball is what was asked, to a few cm/s
    assert np.median(np.linalg.norm(v_model - v_out, axis=1)) < 0.05


def _balls(params, seed: int, n: int = 48):
    """n random launches at a player standing at its start, landing targets on the far
    half, the skills in turn: (pos, vel, spin, root, mat, targets, skills)."""
    rng = np.random.default_rng(seed)
    pos, vel, spin = launch.LaunchDistribution().sample(rng, n, params)
    root = np.tile([-scene.PLAYER_DISTANCE, 0.0, 0.17], (n, 1))
    mat = np.tile(np.eye(3), (n, 1, 1))
    targets = np.stack([rng.uniform(0.35, 1.05, n), rng.uniform(-0.5, 0.5, n)], 1)
    return pos, vel, spin, root, mat, targets, [SKILLS[i % len(SKILLS)] for i in range(n)]


def test_plan_meets_the_ball_after_its_bounce_and_lands_on_target(params):
    pos, vel, spin, root, mat, targets, skills = _balls(params, seed=3)
    n = len(pos)
    plan = planner.plan(pos, vel, spin, root, mat, skills, targets, params)
    assert plan.valid.all()
    # contact after the ball's own-half bounce (the bounce is at x < 0 on the table, then it rises)
    assert (plan.ball_pos[:, 0] < -0.3).all() and (plan.ball_pos[:, 2] > ball.RADIUS).all()
    assert (plan.ball_vel[:, 0] < 0).all()
    # the blade sits one radius behind the ball along the face normal
    np.testing.assert_allclose(np.linalg.norm(plan.ball_pos - plan.point, axis=1), ball.RADIUS, atol=1e-9)
    lands = ~np.isnan(plan.predicted_landing[:, 0])
    assert lands.mean() >= 0.75
    err = np.linalg.norm(plan.predicted_landing[lands, :2] - targets[lands], axis=1)
    assert np.median(err) < 0.05
    # forehands on the forehand face, backhands on the backhand one
    faces = {s: f for s, f in zip(skills, plan.face)}
    assert faces["forehand_drive"] == 1 and faces["backhand_drive"] == -1


def test_plan_prefers_the_skills_side(params):
    """Balls crossing in front of the player from its left to its right: the forehand
    meets each one no further left than the backhand does, and some clearly further right."""
    root, mat = np.array([[-scene.PLAYER_DISTANCE, 0.0, 0.17]]), np.eye(3)[None]
    shift = []
    for vx in (-2.0, -3.0):
        for vy in (-1.0, -1.5, -2.0, -2.5):
            ball_state = (np.array([[-0.3, 0.6, 0.25]]), np.array([[vx, vy, 0.5]]), np.zeros((1, 3)))
            fore = planner.plan(*ball_state, root, mat, ["forehand_drive"], [[0.7, 0.0]], params)
            back = planner.plan(*ball_state, root, mat, ["backhand_drive"], [[0.7, 0.0]], params)
            assert fore.valid[0] and back.valid[0]
            shift.append(back.ball_pos[0, 1] - fore.ball_pos[0, 1])      # > 0: the forehand meets it further right
    assert min(shift) >= -1e-9 and max(shift) > 0.05


def test_ik_reaches_points_in_front_and_right(ik):
    for point in ([0.45, -0.5, 0.05], [0.6, -0.4, 0.1], [0.3, -0.7, 0.0]):
        q, pos_err, normal_err = ik.solve(point, [0.95, 0.0, 0.3], humanoid.DEFAULT_POSE, iters=30)
        assert pos_err < 0.01 and normal_err < 0.05
        assert (q >= humanoid.JOINT_RANGES[:, 0] - 1e-12).all() and (q <= humanoid.JOINT_RANGES[:, 1] + 1e-12).all()
        got, rot = ik.paddle_pose(q)
        np.testing.assert_allclose(got, point, atol=0.01)
    # the legs are never moved by the arm's solve
    legs = [i for i, name in enumerate(humanoid.JOINT_NAMES) if "hip" in name or "knee" in name or "ankle" in name]
    np.testing.assert_array_equal(q[legs], humanoid.DEFAULT_POSE[legs])


def test_ik_out_of_reach_reports_the_error(ik):
    _, pos_err, _ = ik.solve([1.5, 0.0, 0.0], [1.0, 0.0, 0.0], humanoid.DEFAULT_POSE, iters=30)
    assert pos_err > 0.4


def test_hermite_ends_and_backswing():
    start, end, vel = np.zeros(3), np.array([0.3, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])
    np.testing.assert_allclose(hermite(start, end, vel, 0.25, 0.0), start)
    np.testing.assert_allclose(hermite(start, end, vel, 0.25, 0.25), end)
    h = 1e-5
    speed = (hermite(start, end, vel, 0.25, 0.25) - hermite(start, end, vel, 0.25, 0.25 - h)) / h
    np.testing.assert_allclose(speed, vel, rtol=1e-3)
    # a backswing comes out where D * v exceeds three times the distance (0.75 m against 0.6 m)
    near = np.array([0.2, 0.0, 0.0])
    assert hermite(start, near, vel, 0.25, 0.05)[0] < 0
    assert hermite(start, end, vel, 0.25, 0.05)[0] > 0      # 0.75 m against 0.9 m: straight in


def test_controller_needs_a_world_and_meets_the_ball():
    from world.env import EnvConfig, TableTennisEnv
    from world.referee import AGENT

    ctrl = InterceptionController()
    with pytest.raises(RuntimeError, match="bind"):
        ctrl.act(None, torch.zeros(2, dtype=torch.long), torch.zeros(2, 2))
    n = 6
    env = TableTennisEnv(EnvConfig(num_envs=n, opponent=False, launch_pool=4, max_time=3.0))
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng(2), n, env.ball.params)
    ctrl.bind(env)
    skill = torch.tensor([0, 3, 1, 4, 0, 3])
    target = torch.tensor([[0.7, 0.0], [0.7, 0.2], [0.5, -0.2], [0.9, 0.1], [0.6, 0.3], [0.8, -0.3]])
    runs, hits = [], []
    for _ in range(2):
        env.reset(None, ball_state=(pos, vel, spin))
        ctrl.reset(np.arange(n))
        actions, hit = [], np.zeros(n, bool)
        for _ in range(45):
            a = ctrl.act(env.observe()[0], skill, target)
            assert a.shape == (n, humanoid.NUM_JOINTS) and torch.isfinite(a).all()
            actions.append(a)
            hit |= env.step(a).events["paddle"].numpy() == AGENT
        runs.append(torch.stack(actions))
        hits.append(hit)
    assert torch.equal(runs[0], runs[1])        # deterministic: the same balls, the same strokes
    # an untrained or standing player meets none of these (the ready pose is 1 m off);
    # the planned strokes meet most
    assert hits[0].sum() >= 3
    # nobody fell
    assert (env.state()[0]["pos"][:, 0, 2] - scene.FLOOR_Z > 0.5).all()


def test_ready_stance_and_lean_stay_balanced():
    """The athletic stance (off by default) stands lower than the straight one and holds,
    with the sideways lean on, through 2 s without a ball."""
    import dataclasses

    from world.env import EnvConfig, TableTennisEnv
    from training.skills.interception.controller import READY_STANCE, StrokeTiming

    env = TableTennisEnv(EnvConfig(num_envs=1, opponent=False, launch_pool=4, max_time=30.0))
    heights = {}
    for name, stance, lean in (("straight", None, 0.0), ("athletic", READY_STANCE, 0.4)):
        ctrl = InterceptionController(stance=stance, timing=dataclasses.replace(StrokeTiming(), lean_gain=lean))
        env.reset(None, ball_state=(np.array([[1.5, 0.0, 0.3]]), np.array([[5.0, 0.0, 0.0]]), np.zeros((1, 3))))
        ctrl.bind(env).reset([0])
        for _ in range(60):
            env.step(ctrl.act(env.observe()[0], torch.zeros(1, dtype=torch.long), torch.zeros(1, 2)))
        heights[name] = env.state()[0]["pos"][0, 0, 2] - scene.FLOOR_Z
    assert heights["athletic"] > 0.75 and heights["straight"] > 0.85      # both standing
    assert heights["straight"] - heights["athletic"] > 0.02               # the knees bend


def test_plan_tries_another_contact_when_the_first_has_no_landing(params, monkeypatch):
    pos, vel, spin, root, mat, targets, skills = _balls(params, seed=5)
    # fewer speeds to fall back on, so that more first choices have no stroke that lands
    monkeypatch.setattr(planner, "SPEED_FACTORS", planner.SPEED_FACTORS[:4])
    with_retries = planner.plan(pos, vel, spin, root, mat, skills, targets, params)
    monkeypatch.setattr(planner, "RETRIES", 0)
    first_only = planner.plan(pos, vel, spin, root, mat, skills, targets, params)
    lands, lands_first = (~np.isnan(p.predicted_landing[:, 0]) for p in (with_retries, first_only))
    # every ball that landed on its first choice keeps that choice; some more land now (with the
    # deeper aim past the net 45 of these 48 first choices land, and the retries add 2)
    assert (lands >= lands_first).all() and lands.sum() >= lands_first.sum() + 2
    same = lands_first
    np.testing.assert_array_equal(with_retries.time[same], first_only.time[same])
    changed = lands & ~lands_first
    assert (np.abs(with_retries.time[changed] - first_only.time[changed]) > planner.RETRY_GAP * planner.PREDICT_DT - 1e-9).all()


def test_face_turn_never_passes_through_zero():
    from training.skills.interception.controller import turn

    forehand, backhand = np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])
    for s in np.linspace(0, 1, 11):
        assert np.linalg.norm(turn(forehand, backhand, s)) > 0.49
    np.testing.assert_allclose(turn(forehand, backhand, 0.0), forehand)
    np.testing.assert_allclose(turn(forehand, backhand, 1.0), backhand)
    # alike normals blend as they are
    np.testing.assert_allclose(turn(forehand, forehand, 0.5), forehand)


def test_ik_refuses_a_zero_normal(ik):
    with pytest.raises(ValueError, match="non-zero normal"):
        ik.solve([0.4, -0.3, 0.1], [0.0, 0.0, 0.0], np.array(humanoid.DEFAULT_POSE))
