"""Ball events from a reconstructed rally: rallies flown with the project's ball
physics (pipeline.fixtures.ball_logs strokes), projected through a broadcast
camera with pixel noise, reconstructed by ball3d, then events.find_events."""
import numpy as np
import pytest

from pipeline.fixtures.ball_logs import LogConfig, simulate_rallies
from pipeline.video_annotation import events as E
from pipeline.video_annotation.ball3d import fly, reconstruct_ball_3d
from pipeline.video_annotation.camera import Camera
from training.sim.ball import BallParams

FPS = 50
SIDE = Camera.look_at((0.4, -7.0, 3.5), (0, 0, 0), 1800.0)       # high side view


def physics_rally(seed=0, shots=4, fps=FPS, tail=0.4):
    """A rally sampled at ``fps``: times, positions, frames and the true strokes
    (time, contact point, incoming and outgoing velocity, spin, striker side)
    and table bounces (time, point), all from training.sim.ball."""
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
        p, v, bnc = fly(state, tau, BallParams())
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
    return r, traj, E.find_events(traj, r["frames"], camera=SIDE)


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
            assert h.meet_m > E.MAX_MEET_M and h is ev.hits[-1]
        else:
            assert h.meet_m < E.MAX_MEET_M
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
    assert E.classify_boundary(a([-1.5, 0, 0.2]), 0.02, a([-5.0, 0, -1]), a([6.0, 0, 2]))[0] == "hit"
    # at the table top, vz turns up, no reversal: bounce
    assert E.classify_boundary(a([0.8, 0.1, 0.03]), 0.02, a([5.0, 0, -3]), a([4.5, 0, 2]))[0] == "bounce"
    # same, but the flights are far apart: neither
    assert E.classify_boundary(a([0.8, 0.1, 0.03]), 0.8, a([5.0, 0, -3]), a([4.5, 0, 2]))[0] == "none"
    # mid-air, no reversal: a cut of the fit, not an event
    assert E.classify_boundary(a([0.2, 0.1, 0.4]), 0.01, a([5.0, 0, 1]), a([5.0, 0, 0.8]))[0] == "none"
    # far apart in 3D but meeting in the image, with a reversal: a hit (one flight off in depth)
    assert E.classify_boundary(a([1.6, 0.3, 0.2]), 0.7, a([4.0, 0, -1]), a([-9.0, 0, 1]), image_only=True)[0] == "hit"


def test_hits_2d_side_view():
    r = physics_rally(seed=3, shots=4)
    uv = observe(SIDE, r["pos"], 2)
    found = E.hits_2d(SIDE, r["times"], uv)
    true = [h["t"] for h in r["hits"][1:]]
    assert len(found) == len(true)
    assert all(abs(f - t) <= 1.0 / FPS for f, t in zip(found, true))


def test_hits_2d_end_on_view():
    r = physics_rally(seed=3, shots=4)
    end_on = Camera.look_at((-4.5, 0.2, 2.8), (0, 0, 0), 2200.0)
    found = E.hits_2d(end_on, r["times"], observe(end_on, r["pos"], 2))
    true = [h["t"] for h in r["hits"][1:]]
    assert sum(any(abs(f - t) <= 1.0 / FPS for f in found) for t in true) >= len(true) - 1
    # a bounce taken for a hit: at most the serve's own bounce (it goes away from the camera after it)
    bounces = [b[0] for b in r["bounces"][1:]]
    assert not any(abs(f - b) <= 1.0 / FPS for f in found for b in bounces)


def test_extend_matches_the_flight_both_ways():
    state = np.array([-1.2, 0.1, 0.3, 6.0, 0.5, 1.5, 0.0, -150.0, 20.0])
    tau = np.linspace(0, 0.2, 11)
    p, v, _ = fly(state, tau, BallParams())
    fwd = E.extend(p[0, 0], v[0, 0], state[6:], 0.0, tau, BallParams())
    back = E.extend(p[0, -1], v[0, -1], state[6:], 0.2, tau, BallParams())
    assert np.abs(fwd - p[0]).max() < 1e-4 and np.abs(back - p[0]).max() < 1e-4


def test_events_csv(side_rally):
    _, _, ev = side_rally
    rows = E.events_csv(ev).splitlines()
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
    found = E.hits_2d(SIDE, r["times"], uv)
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
    plain = E.find_events(moved, r["frames"], camera=SIDE)
    assert not any(x.segment_in == h.segment_in for x in plain.hits)
    assert any("do not meet" in x["reason"] for x in plain.rejected)
    true = min(r["hits"], key=lambda x: abs(x["t"] - h.t))
    t2d = true["t"] + 0.2 / FPS
    back = E.find_events(moved, r["frames"], camera=SIDE, hits_2d_times=[0.0, t2d])
    got = [x for x in back.hits if x.segment_in == h.segment_in]
    assert len(got) == 1 and got[0].t == t2d and got[0].image_only
    assert got[0].side == true["side"] and np.linalg.norm(got[0].position - true["pos"]) < 0.10
    assert got[0].meet_m > E.MAX_MEET_M
    assert len(back.rejected) == len(plain.rejected) - 1
    # a 2D hit away from the boundary's gap changes nothing
    far = E.find_events(moved, r["frames"], camera=SIDE, hits_2d_times=[h.t + 0.3])
    assert len(far.hits) == len(plain.hits)
    # nor one across a gap longer than MAX_2D_GAP frames (the image flights' meeting is a guess there)
    monkeypatch.setattr(E, "MAX_2D_GAP", 0)
    assert len(E.find_events(moved, r["frames"], camera=SIDE, hits_2d_times=[t2d]).hits) == len(plain.hits)


@pytest.fixture(scope="session")
def sample_annotated(tmp_path_factory):
    """The make-annotate sample's rally (side view, 6 s, seed 0, a cut to a
    close-up; at 960 x 540 for speed, where it scores as at 720p) through the
    annotate chain, evaluated against its truth."""
    from pipeline.fixtures.video import make_broadcast_clip
    from pipeline.video_annotation import annotate as AN
    d = tmp_path_factory.mktemp("events_sample")
    truth = make_broadcast_clip(d, view="side", size=(960, 540), seconds=6.0, seed=0, cut=True,
                                show_progress=False)
    vr = AN.annotate_video(truth.video, d / "out")
    return truth, vr, AN.evaluate(vr, truth)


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
