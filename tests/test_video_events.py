"""Ball events from a reconstructed rally: rallies flown with the project's ball
physics (pipeline.fixtures.ball_logs strokes), projected through a broadcast
camera with pixel noise, reconstructed by ball3d, then events.find_events."""
import numpy as np
import pytest

from pipeline.fixtures.ball_logs import LogConfig, simulate_rallies
from pipeline.video_annotation import events
from pipeline.video_annotation.ball3d.reconstruct import reconstruct_ball_3d
from pipeline.video_annotation.camera import Camera
from world.ball import BallParams
from world.ballistics import fly_through

FPS = 50
SIDE = Camera.look_at((0.4, -7.0, 3.5), (0, 0, 0), 1800.0)       # high side view


def physics_rally(seed=0, shots=4, fps=FPS, tail=0.4):
    """A rally sampled at ``fps``: times, positions, frames and the true strokes
    (time, contact point, incoming and outgoing velocity, spin, striker side)
    and table bounces (time, point), all from world.ball."""
    cfg = LogConfig(n_rallies=1, shots_per_rally=(shots, shots)).clean()
    _, strokes = simulate_rallies(cfg, seed)
    t0 = strokes[0]["time"]
    ends = [s["time"] for s in strokes[1:]] + [strokes[-1]["time"] + tail]
    frames = np.arange(int(np.ceil(t0 * fps)), int(np.floor(ends[-1] * fps)))
    times = frames / fps
    pos = np.full((len(times), 3), np.nan)
    truth_hits, truth_bounces, vel_in = [], [], None
    for s, end in zip(strokes, ends):
        state = np.concatenate([s["pos"], s["vel"], s["spin"]])
        inside = (times >= s["time"]) & (times < end)
        tau = np.concatenate([[0.0], times[inside] - s["time"], [end - s["time"]]])
        p, v, bnc = fly_through(state, tau, BallParams())
        pos[inside] = p[0, 1:-1]
        truth_hits.append({"t": s["time"], "pos": s["pos"], "vel_in": vel_in, "vel_out": s["vel"],
                           "spin": s["spin"], "side": -1 if s["player"] == 0 else 1})
        truth_bounces += [(s["time"] + tb, pb) for tb, pb in bnc]
        vel_in = v[0, -1]
    return {"times": times, "frames": frames, "pos": pos, "hits": truth_hits, "bounces": truth_bounces}


def observe(camera, pos, seed, noise=1.0, miss=0.05):
    rng = np.random.default_rng(seed)
    uv = camera.project(pos) + rng.normal(0, noise, (len(pos), 2))
    uv[rng.random(len(pos)) < miss] = np.nan
    return uv


@pytest.fixture(scope="session")
def side_rally():
    r = physics_rally(seed=3, shots=4)
    traj = reconstruct_ball_3d(SIDE, r["times"], observe(SIDE, r["pos"], 0))
    return r, traj, events.find_events(traj, r["frames"], camera=SIDE)


def match_hits(found, truth, tol):
    """Count of true hits (after the first: it starts the track) with a found hit within tol s."""
    inner = truth[1:]
    return sum(any(abs(f.t - h["t"]) <= tol for f in found) for h in inner), len(inner)


def test_hits_within_one_frame(side_rally):
    r, traj, ev = side_rally
    ok, n = match_hits(ev.hits, r["hits"], 1.0 / FPS)
    assert n == 3 and ok == n
    assert len(ev.hits) == n                      # nothing spurious
    for h in ev.hits:
        true = min(r["hits"], key=lambda x: abs(x["t"] - h.t))
        assert h.side == true["side"]             # the striker's end
        assert np.linalg.norm(h.position - true["pos"]) < 0.10
        assert abs(h.frame - h.t * FPS) <= 0.5 + 1e-9          # nearest frame
        assert np.linalg.norm(h.vel_in - true["vel_in"]) < 0.15 * np.linalg.norm(true["vel_in"])
        if h.image_only:      # the last stroke goes long, no bounce: its flight is off in depth
            assert h.meet_m > events.MAX_MEET_M and h is ev.hits[-1]
        else:
            assert h.meet_m < events.MAX_MEET_M
            assert np.linalg.norm(h.vel_out - true["vel_out"]) < 0.15 * np.linalg.norm(true["vel_out"])
    assert sum(h.image_only for h in ev.hits) <= 1


def test_bounces_side_and_position(side_rally):
    r, traj, ev = side_rally
    true = [b for b in r["bounces"] if b[0] >= r["times"][0]]
    assert len(ev.bounces) == len(true)
    for b, (tt, pt) in zip(ev.bounces, true):
        assert abs(b.t - tt) < 1.0 / FPS
        assert np.linalg.norm(b.position - pt) <= 0.05
        assert b.side == (-1 if pt[0] < 0 else 1)


def test_net_crossings(side_rally):
    r, traj, ev = side_rally
    # one crossing per stroke that starts inside the track (the serve may start before it)
    n_strokes = sum(h["t"] >= r["times"][0] - 1e-9 for h in r["hits"])
    assert len(ev.crossings) >= n_strokes - 1
    pinned = {b.segment for b in traj.bounces}       # flights whose depth a bounce fixes
    checked = [c for c in ev.crossings if c.segment in pinned]
    assert len(checked) >= n_strokes - 1
    for c in checked:
        true_x = np.interp(c.t, r["times"], r["pos"][:, 0])
        assert abs(true_x) < 0.15                 # the true ball is at the net then
        assert c.over and c.clearance > 0         # the fixture's rallies clear the net
        assert abs(c.z - np.interp(c.t, r["times"], r["pos"][:, 2])) < 0.05
    dirs = [c.direction for c in ev.crossings]
    assert all(a == -b for a, b in zip(dirs, dirs[1:]))     # alternate


def test_classify_boundary_rules():
    a = np.array
    # a reversal along the table: hit
    assert events.classify_boundary(a([-1.5, 0, 0.2]), 0.02, a([-5.0, 0, -1]), a([6.0, 0, 2]))[0] == "hit"
    # at the table top, vz turns up, no reversal: bounce
    assert events.classify_boundary(a([0.8, 0.1, 0.03]), 0.02, a([5.0, 0, -3]), a([4.5, 0, 2]))[0] == "bounce"
    # same, with vx reversed (an end-on flight off in depth): still a bounce, no stroke meets the ball there
    assert events.classify_boundary(a([0.9, -0.3, 0.03]), 0.04, a([4.0, 0, -2]), a([-2.2, 0, 4]))[0] == "bounce"
    # ... and no hit at the table top at all (here just after the flight's own bounce; or met in the image only)
    assert events.classify_boundary(a([0.96, -0.35, 0.03]), 0.04, a([2.6, 0, 1.3]), a([-2.2, 0, 4.3]))[0] == "none"
    assert events.classify_boundary(a([-0.4, -0.2, 0.06]), 3.4, a([-8.0, 0, 7]), a([4.0, 0, 1.5]), image_only=True)[0] \
        == "none"
    # same, but the flights are far apart: neither
    assert events.classify_boundary(a([0.8, 0.1, 0.03]), 0.8, a([5.0, 0, -3]), a([4.5, 0, 2]))[0] == "none"
    # mid-air, no reversal: a cut of the fit, not an event
    assert events.classify_boundary(a([0.2, 0.1, 0.4]), 0.01, a([5.0, 0, 1]), a([5.0, 0, 0.8]))[0] == "none"
    # far apart in 3D but meeting in the image, with a reversal: a hit (one flight off in depth)
    assert events.classify_boundary(a([1.6, 0.3, 0.2]), 0.7, a([4.0, 0, -1]), a([-9.0, 0, 1]), image_only=True)[0] == "hit"


def test_hits_2d_side_view():
    r = physics_rally(seed=3, shots=4)
    uv = observe(SIDE, r["pos"], 2)
    found = events.hits_2d(SIDE, r["times"], uv)
    true = [h["t"] for h in r["hits"][1:]]
    assert len(found) == len(true)
    assert all(abs(f - t) <= 1.0 / FPS for f, t in zip(found, true))


def test_hits_2d_end_on_view():
    r = physics_rally(seed=3, shots=4)
    end_on = Camera.look_at((-4.5, 0.2, 2.8), (0, 0, 0), 2200.0)
    found = events.hits_2d(end_on, r["times"], observe(end_on, r["pos"], 2))
    true = [h["t"] for h in r["hits"][1:]]
    assert sum(any(abs(f - t) <= 1.0 / FPS for f in found) for t in true) >= len(true) - 1
    # a bounce taken for a hit: at most the serve's own bounce (it goes away from the camera after it)
    bounces = [b[0] for b in r["bounces"][1:]]
    assert not any(abs(f - b) <= 1.0 / FPS for f in found for b in bounces)


def test_extend_matches_the_flight_both_ways():
    state = np.array([-1.2, 0.1, 0.3, 6.0, 0.5, 1.5, 0.0, -150.0, 20.0])
    tau = np.linspace(0, 0.2, 11)
    p, v, _ = fly_through(state, tau, BallParams())
    fwd = events.extend(p[0, 0], v[0, 0], state[6:], 0.0, tau, BallParams())
    back = events.extend(p[0, -1], v[0, -1], state[6:], 0.2, tau, BallParams())
    assert np.abs(fwd - p[0]).max() < 1e-4 and np.abs(back - p[0]).max() < 1e-4


def test_events_csv(side_rally):
    _, _, ev = side_rally
    rows = events.events_csv(ev).splitlines()
    assert rows[0] == "kind,t,frame,x,y,z,side,detail"
    kinds = [r.split(",")[0] for r in rows[1:]]
    assert kinds.count("hit") == len(ev.hits) and kinds.count("bounce") == len(ev.bounces)
    t = [float(r.split(",")[1]) for r in rows[1:]]
    assert t == sorted(t)


def test_hits_2d_time_where_the_flights_meet():
    """The ball lost for 3 frames after every hit (a washed-out streak): the
    time is where the image flights either side meet, not the gap's middle
    (two frames late)."""
    r = physics_rally(seed=3, shots=4)
    uv = observe(SIDE, r["pos"], 2, miss=0.0)
    true = [h["t"] for h in r["hits"][1:]]
    for t in true:
        uv[(r["times"] > t) & (r["times"] < t + 3.5 / FPS)] = np.nan
    found = events.hits_2d(SIDE, r["times"], uv)
    assert len(found) == len(true)
    assert all(abs(f - t) <= 1.0 / FPS for f, t in zip(found, true))
    seen = r["times"][np.isfinite(uv).all(1)]
    middle = [0.5 * (seen[seen < t].max() + seen[seen > t].min()) for t in true]
    assert all(m - t > 1.0 / FPS for m, t in zip(middle, true))      # what the gap's middle would give


def test_find_events_falls_back_on_the_2d_hit(side_rally, monkeypatch):
    """A boundary whose flights do not meet (one fitted off: here moved 0.6 m,
    its reprojection poor) is a hit where the 2D track shows one in its gap,
    at the 2D time, its point from the well-fitted flight."""
    import dataclasses
    r, traj, ev = side_rally
    h = ev.hits[0]
    seg = traj.segments[h.segment_out]
    segments = list(traj.segments)
    segments[h.segment_out] = dataclasses.replace(seg, rms_px=seg.rms_px + 10.0)     # and fitted poorly
    moved = dataclasses.replace(traj, pos=traj.pos.copy(), segments=segments)
    moved.pos[seg.start:seg.stop] += (0.0, 0.6, 0.3)
    plain = events.find_events(moved, r["frames"], camera=SIDE)
    assert not any(x.segment_in == h.segment_in for x in plain.hits)
    assert any("do not meet" in x["reason"] for x in plain.rejected)
    true = min(r["hits"], key=lambda x: abs(x["t"] - h.t))
    t2d = true["t"] + 0.2 / FPS
    back = events.find_events(moved, r["frames"], camera=SIDE, hits_2d_times=[0.0, t2d])
    got = [x for x in back.hits if x.segment_in == h.segment_in]
    assert len(got) == 1 and got[0].t == t2d and got[0].image_only
    assert got[0].side == true["side"] and np.linalg.norm(got[0].position - true["pos"]) < 0.10
    assert got[0].meet_m > events.MAX_MEET_M
    assert len(back.rejected) == len(plain.rejected) - 1
    # a 2D hit away from the boundary's gap changes nothing
    far = events.find_events(moved, r["frames"], camera=SIDE, hits_2d_times=[h.t + 0.3])
    assert len(far.hits) == len(plain.hits)
    # nor one across a gap longer than MAX_2D_GAP frames (the image flights' meeting is a guess there)
    monkeypatch.setattr(events, "MAX_2D_GAP", 0)
    assert len(events.find_events(moved, r["frames"], camera=SIDE, hits_2d_times=[t2d]).hits) == len(plain.hits)


def _annotated(tmp_path_factory, name, **clip):
    """A 960 x 540 fixture clip through the annotate chain: (truth, VideoResult, evaluation)."""
    from pipeline.fixtures.video.clip import make_broadcast_clip
    from pipeline.video_annotation import annotate
    d = tmp_path_factory.mktemp(name)
    truth = make_broadcast_clip(d, size=(960, 540), show_progress=False, **clip)
    vr = annotate.annotate_video(truth.video, d / "out")
    return truth, vr, annotate.evaluate(vr, truth)


@pytest.fixture(scope="session")
def sample_annotated(tmp_path_factory):
    """The make-annotate sample's rally (side view, 6 s, seed 0, a cut to a
    close-up; at 960 x 540 for speed, where it scores as at 720p) through the
    annotate chain, evaluated against its truth."""
    return _annotated(tmp_path_factory, "events_sample", view="side", seconds=6.0, seed=0, cut=True)


def test_hits_within_one_frame_on_the_sample(sample_annotated):
    """Issue #6 target: hit events within one frame for at least 90 % (the
    sample's six hits after the first of each shot; measured 6 of 6 here and
    at 720p, where ``make annotate`` runs)."""
    truth, vr, e = sample_annotated
    assert e["hits_true"] == 6
    assert e["hits_within_one_frame"] >= 0.9
    found = [h for s in vr.shots if s.status == "ok" for h in s.events.hits]
    assert len(found) <= e["hits_true"] + 2            # nothing spurious (the two shots' first hits aside)
    for h in found:
        true = min(truth.hits, key=lambda x: abs(x["time"] - h.t))
        assert abs(h.t - true["time"]) <= 1.0 / truth.fps
        assert h.side == (-1 if true["player_index"] == 0 else 1)


def test_breaks_find_a_slow_turn_under_the_kink_threshold():
    """A push at the far end of an end-on view turns the ball by a few px per
    frame: no kink (kink_px 8), but one smooth curve fits the stretch far
    worse than two joined at the turn; the break is there, at its time. A
    flight through a perspective camera (no event) has none."""
    from pipeline.video_annotation.ball3d.track import kinks
    rng = np.random.default_rng(4)
    frames = np.arange(30.0)
    turn = 13.4                                            # frames
    s = frames - turn
    p = np.where((s < 0)[:, None], np.stack([400 + 1.5 * s, 200 - 2.0 * s + 0.1 * s * s], 1),
                 np.stack([400 - 0.5 * s, 200 + 2.5 * s + 0.1 * s * s], 1))
    p = p + rng.normal(0, 0.3, p.shape)
    t = frames / FPS
    assert kinks(t, p, 8.0) == []
    found = events._breaks(t, p, 0, len(t), 1.0 / FPS)
    assert len(found) == 1
    tau, at, vb, va = found[0]
    assert abs(tau * FPS - turn) <= 0.2
    assert np.linalg.norm(at - (400, 200)) < 1.0
    assert np.allclose(vb, (1.5, -2.0), atol=0.4) and np.allclose(va, (-0.5, 2.5), atol=0.4)
    # a smooth flight, projected: nothing
    state = np.array([-1.2, 0.1, 0.3, 6.0, 0.5, 1.5, 0.0, -150.0, 20.0])
    pos = fly_through(state, np.arange(25) / FPS, BallParams())[0][0]
    uv = SIDE.project(pos) + rng.normal(0, 0.3, (25, 2))
    assert events._breaks(np.arange(25) / FPS, uv, 0, 25, 1.0 / FPS) == []


def test_hit_takes_the_time_of_a_near_2d_hit(side_rally):
    """A hit of the flights takes the time of a 2D hit within SNAP_2D frames
    of it (the image's turn is measured); one further off changes nothing."""
    r, traj, ev = side_rally
    t0 = ev.hits[0].t
    near = events.find_events(traj, r["frames"], camera=SIDE, hits_2d_times=[t0 + 0.8 / FPS])
    assert near.hits[0].t == pytest.approx(t0 + 0.8 / FPS) and near.hits[0].frame == round(near.hits[0].t * FPS)
    far = events.find_events(traj, r["frames"], camera=SIDE, hits_2d_times=[t0 + 2.0 / FPS])
    assert far.hits[0].t == t0
    assert [h.t for h in near.hits[1:]] == [h.t for h in ev.hits[1:]]


@pytest.fixture(scope="session")
def end_on_annotated(tmp_path_factory):
    """End-on view, seed 1 (orange ball), 2.5 s, no cut, 960 x 540: a far push
    (a slow turn: no kink), a near drive whose contact projects onto the
    table at |x| ~ 1 m and a far push near the end, through the annotate chain."""
    return _annotated(tmp_path_factory, "events_end_on", view="end", seconds=2.5, seed=1, cut=False)


def test_end_on_hits_within_one_frame(end_on_annotated):
    """Measured 0 of 3 within one frame before the 2D breaks, the near-hit rule
    (leaves faster than it came), the two-break search and the 2D fallback;
    3 of 3 now on four renders (the fixture's video bytes differ from run to
    run, its truth does not); the last, a slow push coming back, is the
    marginal one (1.3 frames late on an earlier version), hence 2 of 3."""
    truth, vr, e = end_on_annotated
    assert e["hits_true"] == 3
    assert e["hits_within_one_frame"] >= 2 / 3 - 1e-9
    found = [h for s in vr.shots if s.status == "ok" for h in s.events.hits]
    for h in found:     # nothing spurious: every found hit is within two frames of a true one
        assert min(abs(h.t - x["time"]) for x in truth.hits) <= 2.0 / truth.fps
    assert e["bounce_error_m"]["median"] <= 0.05 and e["landing_error_m"]["median"] <= 0.10


def test_short_flight_after_the_last_hit_is_anchored_at_it():
    """The shot cuts away 4 frames after a stroke: too few observations for a
    free fit (ball3d.track.MIN_OBS), but the ball leaves the paddle where the
    incoming flight puts it at the 2D hit, so the short flight is fitted
    from there (ball3d.join.short_after_hit) and the hit is found on time."""
    from pipeline.video_annotation.ball3d.join import MIN_OBS_SHORT
    from pipeline.video_annotation.ball3d.track import MIN_OBS
    # seed 1: a rally whose last hit leaves 4 frames (seed 3 did with the ball constants
    # before docs/physics.md; with them its hit falls late in a frame and 5 follow)
    r = physics_rally(seed=1, shots=4)
    uv = observe(SIDE, r["pos"], 2, miss=0.0)
    last = r["hits"][-1]
    keep = r["times"] < last["t"] + 4.5 / FPS             # 4 frames after the last hit
    times, uv = r["times"][keep], uv[keep]
    assert MIN_OBS_SHORT <= int(np.sum(times > last["t"])) < MIN_OBS
    cuts = events.hits_2d(SIDE, times, uv)
    assert any(abs(c - last["t"]) <= 1.0 / FPS for c in cuts)
    traj = reconstruct_ball_3d(SIDE, times, uv, events=cuts)
    short = traj.segments[-1]
    assert short.n_obs == int(np.sum(times > last["t"]))
    assert np.linalg.norm(traj.pos[short.start] - r["pos"][keep][short.start]) < 0.05
    ev = events.find_events(traj, r["frames"][keep], camera=SIDE, hits_2d_times=cuts)
    assert any(abs(h.t - last["t"]) <= 1.0 / FPS for h in ev.hits)
    assert sum(abs(h.t - last["t"]) <= 1.0 / FPS for h in ev.hits) == 1


def test_image_only_hit_needs_the_2d_turn(side_rally):
    """Given the 2D hits, an image-only hit (flights that miss each other in
    3D, crossing in the image only) stands only where the 2D track turns too.
    Here the first hit's outgoing flight is pushed 25 % further along the
    camera's rays: the same in the image, off in depth."""
    import dataclasses
    r, traj, ev = side_rally
    h = ev.hits[0]
    seg = traj.segments[h.segment_out]
    far = dataclasses.replace(traj, pos=traj.pos.copy(), vel=traj.vel.copy())
    c = SIDE.centre
    far.pos[seg.start:seg.stop] = c + 1.25 * (far.pos[seg.start:seg.stop] - c)
    far.vel[seg.start:seg.stop] *= 1.25
    plain = events.find_events(far, r["frames"], camera=SIDE)
    lone = [x for x in plain.hits if x.segment_in == h.segment_in]
    assert len(lone) == 1 and lone[0].image_only
    others = [x.t for x in ev.hits[1:]]
    turn = events.find_events(far, r["frames"], camera=SIDE, hits_2d_times=others + [h.t + 0.3 / FPS])
    assert len(turn.hits) == len(plain.hits)
    without = events.find_events(far, r["frames"], camera=SIDE, hits_2d_times=others)
    assert len(without.hits) == len(plain.hits) - 1 and not any(x.segment_in == h.segment_in for x in without.hits)
    assert any("no hit in the 2D track" in x["reason"] for x in without.rejected)


def test_a_hit_near_the_floor_is_a_floor_bounce_not_a_stroke(side_rally, monkeypatch):
    """A hit whose flights meet under FLOOR_HIT_M above the floor is none (a
    ball that left play bouncing there: test_02's frame 247 met 1.1 m under the
    floor): the rally's lowest hit goes once the bound is raised just over it,
    the others stay."""
    from world.scene import FLOOR_Z
    r, traj, ev = side_rally
    assert all(h.position[2] >= FLOOR_Z + events.FLOOR_HIT_M for h in ev.hits) and len(ev.hits) >= 2
    lowest = min(ev.hits, key=lambda h: h.position[2])
    monkeypatch.setattr(events, "FLOOR_HIT_M", float(lowest.position[2] - FLOOR_Z) + 1e-3)
    got = events.find_events(traj, r["frames"], camera=SIDE)
    assert [h.t for h in got.hits] == [h.t for h in ev.hits if h is not lowest]
    assert any("above the floor: a floor bounce" in x["reason"] for x in got.rejected)
