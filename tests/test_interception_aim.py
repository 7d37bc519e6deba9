"""The planner's aim on random op's commands: points just past the net, points at the edges."""
import numpy as np

from data_schemas.skills import SKILL_REGISTRY
from training.skills.interception import planner
from world import ball, scene

# balls at the contact and commanded points just past the net, from random op's strokes in a
# full-physics cooperation bench (own frame: the striker at x < 0); skill, target, pos, vel, spin
NEAR_NET = [
    ("forehand_drive", (0.12, 0.55), (-1.17, 0.37, 0.20), (-2.29, 0.56, 1.37), (-29.8, -111.5, -10.4)),
    ("forehand_smash", (0.16, 0.55), (-1.29, 0.62, 0.36), (-1.46, 0.08, -1.18), (-4.1, -80.1, -0.6)),
    ("forehand_drive", (0.09, -0.13), (-1.24, -0.12, 0.25), (-1.97, 0.15, -0.89), (-7.1, -73.8, -9.3)),
]


def _rows(cases):
    skills = [c[0] for c in cases]
    target = np.array([(*c[1], ball.RADIUS) for c in cases])
    bp, bv, bw = (np.array([c[i] for c in cases], float) for i in (2, 3, 4))
    return skills, target, bp, bv, bw


def _flight(bp, bv, bw, v_out, skills, params):
    """The planned outgoing ball flown (spin as the rubber gives it, from the inverted impact)."""
    _, _, _, w_model = planner.invert_impact(bv, bw, v_out, params)
    return planner.ballistics.fly(bp, v_out, w_model, params, dt=planner.AIM_DT, t_max=2.0,
                                  until=("landing", "net", "floor", "out"))


def test_near_net_points_are_aimed_deeper_over_the_net():
    """No speed factor of the skill lands these points over the net with its margin (the slowed
    drives' topspin takes them into the net, the aim never lifts them: before the deeper aim
    they were planned to fail); the planner now aims deeper, by the smallest shift that lands."""
    params = ball.BallParams()
    skills, target, bp, bv, bw = _rows(NEAR_NET)
    priors = [SKILL_REGISTRY.get(s).prior for s in skills]
    nominal, topspin = np.array([p.speed for p in priors]), np.array([p.topspin for p in priors])
    margin = planner.net_margin(skills)
    for factor in planner.SPEED_FACTORS:   # the commanded point itself: nothing lands and clears
        _, _, _, flight = planner._aimed_strokes(bp, bv, bw, target, topspin, nominal * factor, params)
        clears = flight.cross.happened & (flight.cross.pos[:, 2] > scene.NET_HEIGHT + margin)
        assert not ((flight.kind == "landing") & clears).any()
    normal, paddle_vel, v_out, landing = planner._solve_stroke(bp, bv, bw, target, skills, params)
    assert np.isfinite(landing).all()                 # every stroke is planned to land
    flight = _flight(bp, bv, bw, v_out, skills, params)
    assert (flight.kind == "landing").all()
    assert (flight.cross.pos[:, 2] > scene.NET_HEIGHT + margin).all()
    depth = landing[:, 0] - target[:, 0]
    # deeper, by no more than the largest shift (aiming error of the 40 Hz flights: a few cm)
    assert (depth > 0.05).all() and (depth < max(planner.DEEPER) + 0.1).all()
    np.testing.assert_allclose(landing[:, 1], target[:, 1], atol=0.1)


def test_deeper_aim_is_towards_the_far_half_of_either_player():
    """The opponent player (side +1) aims at x < 0: its deeper aim goes to more negative x,
    the mirror of the agent's."""
    params = ball.BallParams()
    skills, target, bp, bv, bw = _rows(NEAR_NET)
    mirror = np.array([-1.0, -1.0, 1.0])
    *_, landing = planner._solve_stroke(bp, bv, bw, target, skills, params)
    *_, mirrored = planner._solve_stroke(bp * mirror, bv * mirror, bw * mirror, target * mirror, skills, params)
    np.testing.assert_allclose(mirrored, landing * mirror, atol=1e-6)


def test_edge_points_are_aimed_inside():
    """A commanded point at a side line or the end line (either half) is aimed EDGE_AIM inside
    it; a point inside that band is aimed where it is."""
    e, L, W = planner.EDGE_AIM, ball.HALF_L, ball.HALF_W
    t = np.array([[1.35, 0.75], [0.6, -0.75], [-1.35, -0.74], [-0.2, 0.7], [0.7, 0.1], [-0.9, -0.3]])
    got = planner.inside_edges(t)
    np.testing.assert_allclose(got, [[L - e, W - e], [0.6, -(W - e)], [-(L - e), -(W - e)], [-0.2, W - e],
                                     [0.7, 0.1], [-0.9, -0.3]])
    params = ball.BallParams()
    # a forehand drive from a ball over the end line, commanded to the far corner
    bp, bv, bw = np.array([[-1.3, -0.3, 0.25]]), np.array([[-4.0, 0.2, 0.5]]), np.array([[0.0, -60.0, 0.0]])
    *_, landing = planner._solve_stroke(bp, bv, bw, np.array([[1.35, 0.74, ball.RADIUS]]), ["forehand_drive"], params)
    np.testing.assert_allclose(landing[0, :2], [L - e, W - e], atol=0.06)
