"""Retargeting mocap strokes onto the sim humanoid (pipeline/mocap/retarget/).

Clips are built in memory from the fixture generator (pipeline/fixtures: exact
joint positions, rotations and markers), short (two strokes at 120 Hz) to stay fast.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data_schemas import base, mocap_clip, motion_library, reference_motion, segments as segments_schema
from data_schemas.skills import SKILL_INDEX
from pipeline.fixtures.c3d_writer import MARKER_LABELS, marker_trajectories
from pipeline.fixtures.skeleton import Skeleton
from pipeline.fixtures.strokes import StrokeSynthesizer
from pipeline.mocap.retarget import maps
from pipeline.mocap.retarget.cli import main as retarget_main
from pipeline.mocap.retarget.clip import retarget_clip
from pipeline.mocap.retarget.config import RetargetConfig, RetargetError
from pipeline.mocap.retarget.motion import resample
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid
from world import humanoid

FPS = 120


def _synth(skills=("forehand_drive", "backhand_push"), seed=0, height=1.75):
    skel = Skeleton(height)
    return skel, StrokeSynthesizer(skel, np.random.default_rng([seed, 0, 0])).build_clip(list(skills), FPS)


def _segments(motion, n):
    return [{"index": i, "skill": s.skill, "skill_index": SKILL_INDEX[s.skill], "start": s.start, "end": s.end,
             "start_frame": int(round(s.start * FPS)), "end_frame": min(n - 1, int(round(s.end * FPS))),
             "label_source": "manual", "confidence": 1.0, "contact": s.contact}
            for i, s in enumerate(motion.strokes)]


def bvh_clip(skel, motion, name="take", names=None):
    n, J = len(motion.time), len(skel.names)
    quat = Rotation.from_matrix(motion.world_rot.reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(n, J, 4)
    meta = {"clip": name, "source_format": "bvh", "fps": FPS, "n_frames": n, "up_axis": "z", "events": [],
            "joint_names": list(names or skel.names), "parents": skel.parents.tolist()}
    return base.Artifact("mocap_clip", meta, {"joint_positions": motion.world_pos.astype(np.float32),
                                              "joint_rotations": quat.astype(np.float32)})


def c3d_clip(skel, motion, name="take", gaps=()):
    pts = marker_trajectories(skel, motion.world_pos, motion.world_rot)
    for marker, a, b in gaps:
        pts[a:b, MARKER_LABELS.index(marker)] = np.nan
    meta = {"clip": name, "source_format": "c3d", "fps": FPS, "n_frames": len(pts), "up_axis": "z",
            "events": [], "marker_names": list(MARKER_LABELS)}
    return base.Artifact("mocap_clip", meta, {"marker_positions": pts.astype(np.float32)})


@pytest.fixture(scope="module")
def synth():
    skel, motion = _synth()
    return skel, motion, _segments(motion, len(motion.time))


@pytest.fixture(scope="module")
def sim():
    return SimHumanoid()


@pytest.fixture(scope="module")
def bvh_result(synth, sim):
    skel, motion, segs = synth
    return retarget_clip(bvh_clip(skel, motion), segs, sim=sim)


# ----------------------------------------------------------------------------- quality on BVH

def test_keypoint_error_after_scaling(bvh_result):
    motions, tg, _ = bvh_result
    for m in motions:
        q = m.quality
        assert q["mean_keypoint_error_cm"] < 3.0, q     # IK fit to the scaled targets
        assert q["mean_raw_keypoint_error_cm"] < 6.0, q  # vs the source scaled by height only
        assert q["mean_paddle_error_cm"] < 2.0, q
    assert 0.95 < tg.scale["leg"] < 1.0 and 0.95 < tg.scale["height"] < 1.05   # 1.75 m subject -> 1.70 m


def test_root_joint_placement_does_not_move_the_sim(synth, sim, bvh_result):
    """Exporters put the root joint anywhere on the pelvis (the CMU conversion's above and
    behind the hips): the sim's pelvis follows the hip joints, so a root moved 10 cm up
    and 5 cm back in the pelvis frame leaves the motion where it was; taking the root as
    the pelvis (pelvis_from_hips off) moves it by centimetres."""
    skel, motion, segs = synth
    clip = bvh_clip(skel, motion)
    root = clip.meta["joint_names"].index("Hips")
    rot = Rotation.from_quat(clip.arrays["joint_rotations"][:, root].astype(np.float64), scalar_first=True)
    moved = base.Artifact("mocap_clip", clip.meta, dict(clip.arrays))
    moved.arrays["joint_positions"] = clip.arrays["joint_positions"].copy()
    moved.arrays["joint_positions"][:, root] += rot.apply([-0.05, 0.0, 0.10]).astype(np.float32)
    same, _, _ = retarget_clip(moved, segs[:1], sim=sim)
    ref = bvh_result[0][0]
    assert np.abs(same[0].source["body_pos"] - ref.source["body_pos"]).max() < 1e-4
    assert same[0].quality["mean_capture_error_cm"] == pytest.approx(ref.quality["mean_capture_error_cm"], abs=0.01)
    old, _, _ = retarget_clip(moved, segs[:1], RetargetConfig(pelvis_from_hips=False), sim=sim)
    assert np.abs(old[0].source["body_pos"][:, 0] - ref.source["body_pos"][:, 0]).max() > 0.03


def test_joint_limits_floor_and_skating(bvh_result, sim):
    motions, _, _ = bvh_result
    for m in motions:
        q = m.source["dof_pos"]
        assert np.all(q >= humanoid.JOINT_RANGES[:, 0] - 1e-9) and np.all(q <= humanoid.JOINT_RANGES[:, 1] + 1e-9)
        assert m.quality["joint_limit_violations"] == 0
        low = sim.sole_heights(m.source["body_pos"], m.source["body_quat"])
        assert low.min() > -0.003                      # not through the floor (3 mm)
        assert m.quality["contact_frames"] > 0
        assert m.quality["foot_skating_cm_per_frame"] < 0.1
        assert m.quality["max_contact_float_cm"] < 1.0  # a planted source foot is on the sim floor


def test_smoothness(bvh_result):
    motions, _, _ = bvh_result
    for m in motions:
        # p99 over joints and frames; the max is dominated by the shoulder passing its
        # hinge-chain gimbal lock (arm straight forward), a property of the model.
        assert m.quality["p99_joint_acc"] < 1000.0, m.quality
        assert m.quality["max_joint_acc"] < 10000.0, m.quality
        assert np.abs(m.source["dof_vel"]).max() < 60.0


def test_schema_arrays_are_consistent(bvh_result, sim):
    motions, _, _ = bvh_result
    m = motions[0]
    arr = m.source
    assert np.allclose(np.linalg.norm(arr["root_quat"], axis=-1), 1.0)
    # body 0 is the pelvis = the root
    assert np.allclose(arr["body_pos"][:, 0], arr["root_pos"], atol=1e-9)
    # joint velocities match the finite differences of the joint angles
    fd = np.gradient(arr["dof_pos"], 1.0 / FPS, axis=0)
    assert np.allclose(arr["dof_vel"][1:-1], fd[1:-1], atol=1e-6)
    # the paddle sits at the site offset in the right hand
    k = len(arr["dof_pos"]) // 2
    hand = humanoid.BODY_NAMES.index("right_hand")
    R = Rotation.from_quat(arr["body_quat"][k, hand], scalar_first=True).as_matrix()
    assert np.allclose(arr["paddle_pos"][k], arr["body_pos"][k, hand] + R @ sim.paddle_pos, atol=1e-9)


def test_resampled_to_training_rate(bvh_result):
    motions, _, _ = bvh_result
    m = motions[0]
    src, tr = m.source, m.train
    n_src = len(src["dof_pos"])
    assert len(tr["dof_pos"]) == int(np.floor((n_src - 1) / FPS * 30 + 1e-9)) + 1
    # every 4th source frame is a 30 Hz frame: the resampled state equals it
    k = np.arange(len(tr["dof_pos"]))
    assert np.allclose(tr["dof_pos"], src["dof_pos"][4 * k], atol=1e-9)
    assert np.allclose(np.abs(np.sum(tr["root_quat"] * src["root_quat"][4 * k], -1)), 1.0, atol=1e-9)
    assert np.allclose(tr["body_pos"], src["body_pos"][4 * k], atol=1e-6)


def test_resample_between_frames(sim):
    """Linear joints and slerp root at half-way times."""
    q = np.tile(sim.model.qpos0, (2, 1))
    q[1, 3:7] = [np.cos(0.5), 0.0, 0.0, np.sin(0.5)]       # 1 rad about z
    q[1, sim.index.qpos_adr[0]] = 0.4
    out = resample(sim, q, 1.0, 2.0)
    assert len(out["dof_pos"]) == 3
    assert out["dof_pos"][1, 0] == pytest.approx(0.2)
    assert np.allclose(out["root_quat"][1], [np.cos(0.25), 0, 0, np.sin(0.25)])


def test_low_frame_rate_source(synth, sim):
    """A 30 Hz capture (every 4th frame) retargets as well: more IK iterations per frame."""
    skel, motion, segs = synth
    clip = bvh_clip(skel, motion)
    clip.meta.update(fps=30, n_frames=len(motion.time[::4]))
    clip.arrays = {k: v[::4] for k, v in clip.arrays.items()}
    low = [dict(s, start_frame=s["start_frame"] // 4, end_frame=s["end_frame"] // 4) for s in segs]
    motions, _, _ = retarget_clip(clip, low, sim=sim)
    for m in motions:
        assert m.quality["mean_keypoint_error_cm"] < 3.0 and m.quality["mean_paddle_error_cm"] < 2.0, m.quality
        assert len(m.train["dof_pos"]) == len(m.source["dof_pos"])   # already at the training rate


def test_one_frame_segment(synth, sim):
    skel, motion, segs = synth
    one = dict(segs[0], start_frame=0, end_frame=0)   # also: no room for the lead-in
    motions, _, _ = retarget_clip(bvh_clip(skel, motion), [one], sim=sim)
    assert len(motions[0].source["dof_pos"]) == 1 and len(motions[0].train["dof_pos"]) == 1
    assert np.all(motions[0].source["dof_vel"] == 0.0)


def test_determinism(synth, sim, bvh_result):
    skel, motion, segs = synth
    again, _, _ = retarget_clip(bvh_clip(skel, motion), segs[:1], sim=SimHumanoid())
    assert np.array_equal(again[0].source["dof_pos"], bvh_result[0][0].source["dof_pos"])


def test_strokes_solved_apart_are_the_same(synth, sim, bvh_result):
    """Each stroke starts cold: a stroke solved alone (another process's share, as the
    bench deals strokes out) is the very motion it is among the others."""
    skel, motion, segs = synth
    alone, _, _ = retarget_clip(bvh_clip(skel, motion), segs[1:], sim=sim)
    assert np.array_equal(alone[0].source["dof_pos"], bvh_result[0][1].source["dof_pos"])


def test_cold_start_stops_once_converged(synth, sim, bvh_result):
    """The cold start stops well inside its 40-iteration budget and the stroke is the one a
    full budget gives (the lead-in tracks on from there)."""
    from pipeline.mocap.retarget.ik import Solver
    from pipeline.mocap.retarget.source import map_source
    from pipeline.mocap.retarget.targets import build_targets

    skel, motion, segs = synth
    cfg = RetargetConfig()
    tg = build_targets(map_source(bvh_clip(skel, motion), sim), sim, cfg)
    solver = Solver(sim, cfg)
    solver.solve(tg, range(segs[0]["start_frame"], segs[0]["start_frame"] + 1))
    assert 1 < solver.cold_start_steps < cfg.first_iterations
    full, _, _ = retarget_clip(bvh_clip(skel, motion), segs, RetargetConfig(first_tolerance=0.0), sim=sim)
    for mine, ref in zip(bvh_result[0], full):
        assert np.abs(mine.source["dof_pos"] - ref.source["dof_pos"]).max() < 1e-2
        assert mine.quality["mean_keypoint_error_cm"] == pytest.approx(ref.quality["mean_keypoint_error_cm"], abs=0.02)


def test_no_dependence_on_first_frame(synth, sim, bvh_result):
    skel, motion, segs = synth
    for shift, cfg in ((25, RetargetConfig()), (40, RetargetConfig(lead_in_s=0.0))):
        late = dict(segs[1], start_frame=segs[1]["start_frame"] + shift)
        m, _, _ = retarget_clip(bvh_clip(skel, motion), [late], cfg, sim=sim)
        full = bvh_result[0][1].source["dof_pos"][shift:]
        diff = np.abs(m[0].source["dof_pos"] - full).max(axis=1)
        assert diff[5:].max() < 1e-2, (shift, diff[:10])   # a cold start, warm-started on


# ----------------------------------------------------------------------------- maps

def test_mixamo_prefix_and_user_map(synth, sim, tmp_path, bvh_result):
    skel, motion, segs = synth
    mixamo = bvh_clip(skel, motion, names=["mixamorig:" + n for n in skel.names])
    assert maps.pick_map(mixamo.meta["joint_names"], "bvh")["name"] == "mixamo"
    m1, _, src = retarget_clip(mixamo, segs[:1], sim=sim)
    assert src.map_name == "mixamo"
    assert np.allclose(m1[0].source["dof_pos"], bvh_result[0][0].source["dof_pos"], atol=1e-6)

    renamed = ["j_" + n.lower() for n in skel.names]
    user = {"name": "studio", "kind": "joints",
            "pos": {b: "j_" + v.lower() for b, v in maps.VICON["pos"].items()},
            "rot": {b: ["j_spine2", "j_spine1"] if b == "torso" else "j_" + v.lower()
                    for b, v in maps.VICON["rot"].items()}}
    path = tmp_path / "map.json"
    path.write_text(json.dumps(user))
    m2, _, src = retarget_clip(bvh_clip(skel, motion, names=renamed), segs[:1], user_map=maps.load_map(path),
                                  sim=sim)
    assert src.map_name == "studio"
    assert np.allclose(m2[0].source["dof_pos"], bvh_result[0][0].source["dof_pos"], atol=1e-6)


def test_user_marker_map_by_renaming(synth, sim, tmp_path):
    skel, motion, segs = synth
    clip = c3d_clip(skel, motion)
    clip.meta["marker_names"] = ["Sub1:" + n for n in MARKER_LABELS]
    _, _, src = retarget_clip(clip, segs[:1], sim=sim)       # a Vicon subject namespace is stripped
    assert src.map_name == "plug_in_gait"
    clip.meta["marker_names"] = ["Sub1_" + n for n in MARKER_LABELS]
    with pytest.raises(RetargetError, match="no markers for sim bodies pelvis.*LASI"):   # plain Plug-in-Gait names are not there
        retarget_clip(clip, segs[:1], sim=sim)
    path = tmp_path / "studio_markers.json"
    path.write_text(json.dumps({"base": "plug_in_gait", "rename": {n: "Sub1_" + n for n in MARKER_LABELS}}))
    user = maps.load_map(path)
    motions, _, src = retarget_clip(clip, segs[:1], user_map=user, sim=sim)
    assert src.map_name == "studio_markers" and motions[0].quality["mean_keypoint_error_cm"] < 3.0
    path.write_text(json.dumps({"base": "nope"}))
    with pytest.raises(maps.MapError, match="unknown base"):
        maps.load_map(path)


def test_missing_joint_in_map(synth, sim):
    skel, motion, segs = synth
    names = ["Wrist_R" if n == "RightHand" else n for n in skel.names]
    with pytest.raises(maps.MapError, match="RightHand"):
        maps.pick_map(names, "bvh")
    bad = json.loads(json.dumps(maps.VICON))
    bad["pos"]["right_hand"] = "NoSuchJoint"
    with pytest.raises(RetargetError, match="NoSuchJoint"):
        retarget_clip(bvh_clip(skel, motion), segs[:1], user_map=bad, sim=sim)


def test_malformed_user_map(tmp_path):
    path = tmp_path / "map.json"
    path.write_text(json.dumps({"kind": "joints", "pos": {}, "rot": {}}))
    with pytest.raises(maps.MapError, match="pelvis"):
        maps.load_map(path)
    path.write_text("{not json")
    with pytest.raises(maps.MapError, match="cannot read"):
        maps.load_map(path)


# ----------------------------------------------------------------------------- C3D markers

def test_c3d_markers_with_gaps(synth, sim):
    skel, motion, segs = synth
    gaps = [("RELB", 100, 108), ("LKNE", 200, 300), ("PAD_TOP", 150, 160)]
    motions, tg, src = retarget_clip(c3d_clip(skel, motion, gaps=gaps), segs, sim=sim)
    assert src.map_name == "plug_in_gait" and src.filled_frames > 0
    for m in motions:
        q = m.quality
        assert q["mean_keypoint_error_cm"] < 3.0, q
        assert q["mean_raw_keypoint_error_cm"] < 6.0, q
        assert q["mean_paddle_error_cm"] < 3.0, q
        assert q["joint_limit_violations"] == 0 and q["max_floor_penetration_cm"] < 0.3
    # outside the gaps the paddle orientation from the PAD_* markers is the truth (normal = site z)
    ok = np.ones(len(motion.time), bool)
    ok[140:170] = False
    dots = np.sum(tg.paddle_rot[ok][:, :, 2] * motion.paddle_normal[ok], axis=-1)
    assert dots.min() > 0.9999


def test_c3d_marker_noise_is_filtered(synth, sim):
    """2 mm marker noise: the low-pass keeps the joints smooth and the feet still."""
    skel, motion, segs = synth
    clip = c3d_clip(skel, motion)
    noise = np.random.default_rng(0).normal(0.0, 0.002, clip.arrays["marker_positions"].shape)
    clip.arrays["marker_positions"] += noise.astype(np.float32)
    motions, _, _ = retarget_clip(clip, segs, sim=sim)
    for m in motions:
        assert m.quality["p99_joint_acc"] < 1000.0, m.quality
        assert m.quality["foot_skating_cm_per_frame"] < 0.15, m.quality
        assert m.quality["mean_keypoint_error_cm"] < 3.0


def test_nan_only_clip(synth, sim):
    skel, motion, segs = synth
    clip = c3d_clip(skel, motion)
    clip.arrays["marker_positions"][:] = np.nan
    with pytest.raises(RetargetError, match="every marker sample is NaN"):
        retarget_clip(clip, segs[:1], sim=sim)


def test_marker_missing(synth, sim):
    skel, motion, segs = synth
    clip = c3d_clip(skel, motion)
    clip.arrays["marker_positions"][:, MARKER_LABELS.index("LASI")] = np.nan
    with pytest.raises(RetargetError, match="no markers for sim bodies pelvis.*LASI"):
        retarget_clip(clip, segs[:1], sim=sim)


# ----------------------------------------------------------------------------- files and CLI

def _save_take(folder, clip, segs, stem):
    path = mocap_clip.save(folder / "clips" / f"{stem}.json", clip.meta, clip.arrays)
    seg_meta = {"clip": clip.meta["clip"], "clip_sha256": base.sha256_file(path), "fps": FPS,
                "n_frames": clip.meta["n_frames"], "segments": segs}
    segments_schema.save(folder / "segments" / f"{stem}.segments.json", seg_meta)
    return path


def test_cli_end_to_end(synth, tmp_path, capsys):
    skel, motion, segs = synth
    _save_take(tmp_path, bvh_clip(skel, motion, name="take_a"), segs, "take_a.bvh")
    _save_take(tmp_path, c3d_clip(skel, motion, name="take_a"), segs, "take_a.c3d")   # same take, both formats
    (tmp_path / "clips" / "junk.json").write_text("{oops")                            # bad input: batch goes on
    wrong = tmp_path / "clips" / "wrong.json"                                         # wrong schema version
    doc = json.loads((tmp_path / "clips" / "take_a.bvh.json").read_text())
    doc["schema_version"] = 99
    wrong.write_text(json.dumps(doc))
    out = tmp_path / "motions"
    rc = retarget_main(["--clips", str(tmp_path / "clips"), "--segments", str(tmp_path / "segments"),
                  "--out", str(out), "--fps", "30"])
    printed = capsys.readouterr()
    assert rc == 1                                   # two bad files reported ...
    assert "junk.json" in printed.err and "schema_version" in printed.err
    assert "take_a" in printed.out and "capture" in printed.out   # ... the good take went through

    lib = motion_library.load(out / "motion_library.json")
    assert lib.meta["fps"] == 30 and len(lib.meta["motions"]) == len(segs)
    assert all("_bvh_" in m["name"] for m in lib.meta["motions"])   # the BVH of the take is preferred
    paths = motion_library.resolve(lib)
    ref = reference_motion.load(paths[0])
    assert ref.meta["fps"] == 30 and ref.meta["joint_names"] == list(humanoid.JOINT_NAMES)
    assert ref.meta["quality"]["mean_marker_error_m"] < 0.05   # against the capture: the 5 cm target
    assert ref.arrays["paddle_pos"].shape == (ref.meta["n_frames"], 3)
    src_lib = motion_library.load(out / "source_120hz" / "motion_library.json")
    assert src_lib.meta["fps"] == FPS
    assert sum(v["count"] for v in src_lib.meta["summary"].values()) == len(segs)
    report = json.loads((out / "quality" / "retarget_quality.json").read_text())
    assert report["clips"]["take_a"]["joint_limit_violations"] == 0
    assert len(report["errors"]) == 2
    assert (out / "quality" / "take_a.png").stat().st_size > 1000


def test_cli_deals_one_clips_strokes_to_processes(synth, sim, tmp_path, bvh_result):
    """--jobs 2 on a single clip: its two strokes go to two processes and come back in
    stroke order, the very motions one process gives."""
    from pipeline.mocap.retarget.cli import _solve_all

    skel, motion, segs = synth
    path = _save_take(tmp_path, bvh_clip(skel, motion), segs, "take.bvh")
    task = (str(path), segs, RetargetConfig(), None, "take", None)
    (motions, _, src, seconds), = list(_solve_all([task], 2, sim))
    assert [m.segment["index"] for m in motions] == [s["index"] for s in segs] and seconds > 0
    for mine, ref in zip(motions, bvh_result[0]):
        assert np.array_equal(mine.source["dof_pos"], ref.source["dof_pos"])
    bad = (str(tmp_path / "clips" / "missing.json"), segs, RetargetConfig(), None, "missing", None)
    problem, = list(_solve_all([bad], 2, sim))   # a clip that cannot be read: its one line, once
    assert isinstance(problem, str) and "missing.json" in problem


def test_through_ingest(tmp_path, sim):
    """The real-file path: fixture BVH (two channel orders) and C3D through the ingest stage."""
    from pipeline.mocap import ingest
    from pipeline.fixtures.mocap import generate_mocap_fixtures

    for order in ("ZXY", "XYZ", "YXZ"):
        out = tmp_path / order
        generate_mocap_fixtures(out, seed=5, n_clips=1, strokes_per_clip=1, bvh_channel_order=order,
                                n_long_gaps=0)
        truth = json.loads((out / "mocap_00.truth.json").read_text())
        for fmt in ("bvh", "c3d") if order == "ZXY" else ("bvh",):
            clip = mocap_clip.load(ingest.ingest_file(out / f"mocap_00.{fmt}", out / "clips"))
            n = clip.meta["n_frames"]
            s = truth["strokes"][0]
            seg = {"index": 0, "skill": s["skill"], "skill_index": s["skill_index"], "start": s["start"],
                   "end": s["end"], "start_frame": int(round(s["start"] * clip.meta["fps"])),
                   "end_frame": min(n - 1, int(round(s["end"] * clip.meta["fps"]))),
                   "label_source": "manual", "confidence": 1.0}
            motions, _, _ = retarget_clip(clip, [seg], sim=sim)
            q = motions[0].quality
            assert q["mean_keypoint_error_cm"] < 3.0 and q["mean_raw_keypoint_error_cm"] < 6.0, (order, fmt, q)
            assert q["joint_limit_violations"] == 0 and q["max_floor_penetration_cm"] < 0.3


def test_hand_targets_within_the_sim_arms_reach(sim):
    """A hand target further from the shoulder target than the sim arm reaches is pulled
    onto that reach along the same line; nearer ones and the elbow are left alone."""
    from pipeline.mocap.retarget.maps import KEY_BODIES, KEY_INDEX
    from pipeline.mocap.retarget.targets import _within_reach

    arm = np.linalg.norm(sim.offset["right_lower_arm"]) + np.linalg.norm(sim.offset["right_hand"])
    T = np.zeros((2, len(KEY_BODIES), 3))
    shoulder, elbow, hand = (KEY_INDEX[b] for b in ("right_upper_arm", "right_lower_arm", "right_hand"))
    T[:, shoulder] = [0.0, -0.2, 1.4]
    T[:, elbow] = [0.0, -0.2, 1.0]                          # 0.40 m: beyond the upper arm, kept
    T[0, hand] = T[0, shoulder] + [0.0, -0.6, -0.6]        # 0.85 m away: too far
    T[1, hand] = T[1, shoulder] + [0.3, 0.0, -0.2]         # 0.36 m: reachable
    before = T.copy()
    _within_reach(T, sim, "right_upper_arm", "right_lower_arm", "right_hand", 0.98)
    reach = np.linalg.norm(T[0, hand] - T[0, shoulder])
    assert reach == pytest.approx(0.98 * arm, abs=1e-9)
    assert np.allclose(np.cross(T[0, hand] - T[0, shoulder], before[0, hand] - before[0, shoulder]), 0.0)
    assert np.array_equal(T[1], before[1]) and np.array_equal(T[:, elbow], before[:, elbow])


def test_real_cmu_walk_follows_the_capture():
    """The CMU skeleton (cgspeed conversion; docs/results/2026-12-24-mocap-real.md, not in
    the repository): its root joint sits above the hips and its hands are further from its
    low shoulders than the sim's arm reaches. The sim's hips are at the capture's and the
    elbows do not swing at the speed cap; its short trunk keeps the clip above the 5 cm
    of the issue (the bound below is the figure of the results file, with a margin)."""
    import os
    from pathlib import Path

    path = Path(os.environ.get("TT_MOCAP_REAL", "/work/data/mocap_real")) / "pybvh_cmu_12_01_walk.bvh"
    if not path.is_file():
        pytest.skip(f"real capture not found at {path} (set TT_MOCAP_REAL)")
    from pipeline.mocap.ingest import read_capture
    from pipeline.mocap.retarget.cli import _whole_segment

    clip = read_capture(path)
    art = base.Artifact("mocap_clip", clip.meta, clip.arrays)
    motions, _, _ = retarget_clip(art, [_whole_segment(art)], sim=SimHumanoid())
    q = motions[0].quality
    assert q["speed_capped_frames"] <= 5 and q["acc_at_bound_frames"] == 0, q
    by_body = q["capture_error_cm_by_body"]
    assert max(by_body["pelvis"], by_body["right_thigh"], by_body["left_thigh"]) < 4.0, by_body
    assert q["mean_capture_error_cm"] < 7.0, q


def test_real_cmu_jumps_within_5_cm_of_the_capture():
    """CMU subject 1's jumps (the cgspeed skeleton, whose rest trunk leans back on its
    hips): the chest is calibrated on that lean, so the sim's hips-to-shoulders line leans
    as the capture's, and the clip is within the issue's 5 cm of the capture."""
    import os
    from pathlib import Path

    path = Path(os.environ.get("TT_MOCAP_REAL", "/work/data/mocap_real")) / "cmu_01_01.bvh"
    if not path.is_file():
        pytest.skip(f"real capture not found at {path} (set TT_MOCAP_REAL)")
    from pipeline.mocap.ingest import read_capture
    from pipeline.mocap.retarget.cli import _whole_segment
    from pipeline.mocap.retarget.maps import KEY_BODIES, KEY_INDEX, ROT_INDEX

    clip = read_capture(path)
    art = base.Artifact("mocap_clip", clip.meta, clip.arrays)
    motions, tg, _ = retarget_clip(art, [_whole_segment(art)], sim=SimHumanoid())
    assert motions[0].quality["mean_capture_error_cm"] < 5.0, motions[0].quality
    order = [humanoid.BODY_NAMES.index(b) for b in KEY_BODIES]
    body = motions[0].source["body_pos"][:, order]
    pelvis = tg.rot[:, ROT_INDEX["pelvis"]]

    def lean(points):   # hips -> shoulders, forward of upright in the capture's pelvis frame, degrees
        hips = 0.5 * (points[:, KEY_INDEX["right_thigh"]] + points[:, KEY_INDEX["left_thigh"]])
        shoulders = 0.5 * (points[:, KEY_INDEX["right_upper_arm"]] + points[:, KEY_INDEX["left_upper_arm"]])
        v = np.einsum("nji,nj->ni", pelvis, shoulders - hips)
        return np.degrees(np.arctan2(v[:, 0], v[:, 2])).mean()

    assert abs(lean(body) - lean(tg.raw)) < 3.0


def test_proportions_of_the_capture_against_the_sim(synth, sim, bvh_result):
    """The scaled capture's segments as fractions of the sim's: near 1 for the fixture
    player (built like the sim), and a forearm stretched 30 % shows as such and is flagged
    in the clip report (the capture error has a floor there)."""
    from pipeline.mocap.retarget.quality import clip_report

    skel, motion, segs = synth
    _, tg, src = bvh_result
    ratios = tg.scale["proportions"]
    assert set(ratios) == {"trunk", "hip_width", "shoulder_width", "thigh", "shin", "upper_arm", "forearm"}
    assert all(0.8 < v < 1.2 for v in ratios.values()), ratios   # the fixture player: shoulders 17 % wider
    assert not any(f.startswith("proportions") for f in clip_report(bvh_result[0], tg, src, 1.0)["flags"])
    clip = bvh_clip(skel, motion)
    names = clip.meta["joint_names"]
    pos = clip.arrays["joint_positions"].astype(np.float64)
    for side in ("Right", "Left"):
        elbow, hand = names.index(f"{side}ForeArm"), names.index(f"{side}Hand")
        pos[:, hand] = pos[:, elbow] + 1.3 * (pos[:, hand] - pos[:, elbow])
    long_arms = base.Artifact("mocap_clip", clip.meta, {**clip.arrays, "joint_positions": pos.astype(np.float32)})
    motions, tg2, src2 = retarget_clip(long_arms, segs[:1], sim=sim)
    assert tg2.scale["proportions"]["forearm"] == pytest.approx(1.3 * ratios["forearm"], rel=0.02)
    assert tg2.scale["proportions"]["upper_arm"] == pytest.approx(ratios["upper_arm"], rel=0.01)
    flags = clip_report(motions, tg2, src2, 1.0)["flags"]
    assert any(f.startswith("proportions(") and "forearm=" in f for f in flags), flags
    assert motions[0].quality["speed_capped_frames"] <= bvh_result[0][0].quality["speed_capped_frames"] + 5


@pytest.mark.parametrize("compiled", [True, False])
def test_stacked_frame_tasks_give_minks_qp(sim, compiled, monkeypatch):
    """The solver's one stacked frame task builds the very QP objective that one
    mink.FrameTask per tracked body (same costs) builds, away from the targets and at
    random poses (so the SE(3) log Jacobians are not identities); with mink's compiled
    SE(3) routines and with its Python ones (a mink built without them)."""
    import mink

    from pipeline.mocap.retarget import ik

    if not compiled:
        monkeypatch.setattr(ik, "_native", None)
    elif ik._native is None:
        pytest.skip("this mink has no compiled SE(3) routines")
    from mink.solve_ik import _compute_qp_objective

    from pipeline.mocap.retarget.ik import Solver
    from pipeline.mocap.retarget.rotations import quat_wxyz

    cfg = RetargetConfig()
    solver = Solver(sim, cfg)
    rng = np.random.default_rng(3)
    reference = []
    for b in solver.frames.names:
        name, kind = (humanoid.PADDLE_SITE, "site") if b == "paddle" else (b, "body")
        reference.append(mink.FrameTask(name, kind, position_cost=cfg.position_cost.get(b, 0.0),
                                        orientation_cost=cfg.orientation_cost.get(b, 0.0)))
    for _ in range(3):
        q = solver.q_default.copy()
        q[solver.sim.index.qpos_adr] += rng.uniform(-0.4, 0.4, len(solver.sim.index.qpos_adr))
        solver.conf.update(q)
        poses = np.concatenate([quat_wxyz(Rotation.random(len(reference), random_state=rng).as_matrix()),
                                rng.normal(0.0, 0.5, (len(reference), 3))], axis=1)
        solver.frames.set_targets(poses)
        for task, pose in zip(reference, poses):
            task.set_target(mink.SE3(wxyz_xyz=pose))
        mine = _compute_qp_objective(solver.conf, [solver.frames], 0.0)
        ref = _compute_qp_objective(solver.conf, reference, 0.0)
        assert np.allclose(mine.H, ref.H, rtol=1e-10, atol=1e-10) and np.allclose(mine.c, ref.c, rtol=1e-10, atol=1e-10)
        assert np.abs(ref.c).max() > 1.0    # far from the targets: a real test


def test_feet_keep_a_wider_stance(synth, sim):
    """Ankles 10 cm further apart than the fixture player's (a capture with wider hips):
    the sim's feet go where the capture's are across the floor (foot_capture_blend), not
    where the sim's narrower hips and the capture's bone directions would put them."""
    skel, motion, segs = synth
    clip = bvh_clip(skel, motion)
    names = clip.meta["joint_names"]
    pos = clip.arrays["joint_positions"].astype(np.float64)
    hips = Rotation.from_quat(clip.arrays["joint_rotations"][:, names.index("Hips")].astype(np.float64),
                              scalar_first=True)
    left = hips.apply([0.0, 1.0, 0.0])
    left[:, 2] = 0.0
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    for joint, sign in (("RightFoot", -1.0), ("LeftFoot", 1.0)):
        for j in [names.index(joint)] + [k for k, p in enumerate(clip.meta["parents"]) if p == names.index(joint)]:
            pos[:, j] += sign * 0.05 * left
    wide = base.Artifact("mocap_clip", clip.meta, {**clip.arrays, "joint_positions": pos.astype(np.float32)})
    feet = {}
    for blend in (1.0, 0.0):
        motions, _, _ = retarget_clip(wide, segs[:1], RetargetConfig(foot_capture_blend=blend), sim=sim)
        by_body = motions[0].quality["capture_error_cm_by_body"]
        feet[blend] = max(by_body["right_foot"], by_body["left_foot"])
        assert motions[0].quality["foot_skating_cm_per_frame"] < 0.1
    assert feet[1.0] < 0.5 and feet[0.0] > max(1.0, 5 * feet[1.0]), feet


def test_hinge_limits_are_minks_configuration_limit(sim):
    """The solver's joint-limit rows are mink.ConfigurationLimit's, at poses inside and
    outside the ranges."""
    import mink

    from pipeline.mocap.retarget.ik import HingeLimits

    conf = mink.Configuration(sim.model)
    mine, ref = HingeLimits(sim.model), mink.ConfigurationLimit(sim.model)
    rng = np.random.default_rng(5)
    for spread in (0.1, 3.0):
        q = sim.model.qpos0.copy()
        q[sim.index.qpos_adr] += rng.uniform(-spread, spread, len(sim.index.qpos_adr))
        conf.update(q)
        a, b = mine.compute_qp_inequalities(conf, 1.0), ref.compute_qp_inequalities(conf, 1.0)
        assert np.array_equal(a.G, b.G) and np.allclose(a.h, b.h, rtol=0, atol=1e-12)
    assert (a.h < 0).any()    # the wide spread left some joints outside their ranges


def test_floor_rows_are_mujoco_point_jacobians(sim):
    """The floor limit's rows (from each foot's body Jacobian) equal mj_jac at every
    foot corner near the floor, at poses with the feet on, in and above the floor."""
    import mink
    import mujoco

    from pipeline.mocap.retarget.ik import FloorLimit
    from pipeline.mocap.retarget.sim_humanoid import FEET

    conf, limit = mink.Configuration(sim.model), FloorLimit(sim)
    rng = np.random.default_rng(7)
    jac = np.zeros((3, sim.model.nv))
    counts = []
    for lift in (-0.02, 0.0, 0.03, 0.5):
        q = sim.model.qpos0.copy()
        q[sim.index.qpos_adr] += rng.uniform(-0.3, 0.3, len(sim.index.qpos_adr))
        q[2] += lift
        conf.update(q)
        G, h = limit.rows(sim.model, conf.data)
        ref_rows, ref_h = [], []
        for b in (sim.body_id[f] for f in FEET):
            for c in conf.data.xpos[b] + sim.sole @ conf.data.xmat[b].reshape(3, 3).T:
                if c[2] < limit.band:
                    mujoco.mj_jac(sim.model, conf.data, jac, None, c, b)
                    ref_rows.append(-jac[2].copy())
                    ref_h.append(c[2])
        counts.append(len(ref_h))
        if not ref_h:
            assert G is None
            continue
        assert np.allclose(G, np.array(ref_rows), atol=1e-12) and np.allclose(h, ref_h, atol=1e-15)
    assert max(counts) > 0 and min(counts) == 0


@pytest.mark.parametrize("smooth", [0.0, 0.05])
def test_solver_velocity_is_mink_solve_ik(sim, smooth):
    """The solver's own QP (posture on the diagonal, joint limits as daqp's bounds, the
    floor rows) gives the velocity mink.solve_ik gives for the same tasks and limits, at
    random poses near and in the floor and away from the targets."""
    import mink

    from pipeline.mocap.retarget.ik import Solver
    from pipeline.mocap.retarget.rotations import quat_wxyz

    cfg = RetargetConfig(smooth_cost=smooth)
    solver = Solver(sim, cfg)
    rng = np.random.default_rng(11)
    for lift in (-0.01, 0.0, 0.02):
        q = solver.q_default.copy()
        q[solver.sim.index.qpos_adr] += rng.uniform(-0.5, 0.5, len(solver.sim.index.qpos_adr))
        q[2] += lift
        solver.conf.update(q)
        poses = np.concatenate([quat_wxyz(Rotation.random(len(solver.frames.names), random_state=rng).as_matrix()),
                                rng.normal(0.0, 0.3, (len(solver.frames.names), 3)) + q[:3]], axis=1)
        solver.frames.set_targets(poses)
        previous = q.copy()
        previous[solver.sim.index.qpos_adr] += 0.1
        tasks = list(solver.task_list)
        if smooth:
            solver.smooth.set_target(previous)
            tasks.append(solver.smooth)
        ref = mink.solve_ik(solver.conf, tasks, 1.0, "daqp", damping=cfg.damping, limits=solver.limits)
        mine = solver.velocity(previous if smooth else None)
        assert np.abs(ref).max() > 0.05                      # a real step
        assert np.allclose(mine, ref, rtol=0, atol=1e-7), np.abs(mine - ref).max()


def test_real_tennis_serve_within_5_cm_of_the_capture():
    """A Vicon Plug-in-Gait capture with subject prefixes (Kinetics Toolkit's tennis serve,
    50 Hz, Apache-2.0; not in the repository, TT_MOCAP_EXTRA): ingested, no table tennis
    stroke in it, retarget whole within the issue's 5 cm of the capture (3.61 cm in
    docs/results/2026-12-24-mocap-real.md)."""
    import os
    from pathlib import Path

    path = Path(os.environ.get("TT_MOCAP_EXTRA", "/work/data/mocap_extra")) / "kinematics_tennis_serve.c3d"
    if not path.is_file():
        pytest.skip(f"real capture not found at {path} (set TT_MOCAP_EXTRA)")
    from pipeline.mocap.ingest import read_capture
    from pipeline.mocap.retarget.cli import _whole_segment
    from pipeline.mocap.segment import segment_clip

    clip = read_capture(path)
    assert clip.meta["fps"] == 50.0 and clip.meta["marker_names"][0].startswith("Derrick:")
    assert segment_clip(clip.meta, clip.arrays) == []
    art = base.Artifact("mocap_clip", clip.meta, clip.arrays)
    motions, _, src = retarget_clip(art, [_whole_segment(art)], sim=SimHumanoid())
    q = motions[0].quality
    assert src.map_name == "plug_in_gait" and q["mean_capture_error_cm"] < 4.5, q
    assert q["joint_limit_violations"] == 0 and q["max_floor_penetration_cm"] < 0.5, q


def test_body_scales_are_one_uniform_scale(synth, sim, bvh_result):
    """RetargetConfig.body_scale: the rest-pose similarity fit recovers a known scale of the
    sim's own T-pose (turned, moved); the segment fit a known scale of its segments; every
    choice scales with the subject (a capture 1.25 times larger gets 1/1.25 of the scale);
    the targets and the error against the capture use the chosen scale, and the same motion
    is also measured against the leg-scaled capture for comparison."""
    from pipeline.mocap.retarget.source import map_source
    from pipeline.mocap.retarget.targets import build_targets, rest_scale, segments_scale

    turn = Rotation.from_euler("zyx", [40, 10, -5], degrees=True).as_matrix()
    moved = (sim.rest_keypoints / 0.8) @ turn.T + [0.3, -1.0, 2.0]
    assert rest_scale(moved, sim) == pytest.approx(0.8, rel=1e-9)
    assert segments_scale(sim.rest_keypoints[None] / 0.8, sim) == pytest.approx(0.8, rel=1e-9)

    skel, motion, segs = synth
    clip = bvh_clip(skel, motion)
    big = base.Artifact("mocap_clip", clip.meta, {**clip.arrays,
                                                   "joint_positions": clip.arrays["joint_positions"] * 1.25})
    for how in ("legs", "height", "segments", "rest"):
        cfg = RetargetConfig(body_scale=how)
        tg = build_targets(map_source(clip, sim, cfg=cfg), sim, cfg)
        tg_big = build_targets(map_source(big, sim, cfg=cfg), sim, cfg)
        assert 0.9 < tg.scale["body"] < 1.05, (how, tg.scale)      # a 1.75 m player, a 1.70 m sim
        assert tg_big.scale["body"] == pytest.approx(tg.scale["body"] / 1.25, rel=1e-3), how
        assert tg.scale["body_scale"] == how and (tg.raw_leg is None) == (how == "legs")
        # the capture the error is measured against is scaled by the chosen scale about its floor
        np.testing.assert_allclose(tg_big.raw[..., 2], tg.raw[..., 2], atol=2e-3)
    with pytest.raises(ValueError, match="unknown body scale"):
        build_targets(map_source(clip, sim), sim, RetargetConfig(body_scale="arms"))
    # markers have no rest pose: "rest" is the segment fit there, near the joints' one
    markers = c3d_clip(skel, motion)
    by_markers = {how: build_targets(map_source(markers, sim, cfg=RetargetConfig(body_scale=how)), sim,
                                     RetargetConfig(body_scale=how)).scale["body"] for how in ("rest", "segments")}
    assert by_markers["rest"] == by_markers["segments"]
    joints = build_targets(map_source(clip, sim), sim, RetargetConfig(body_scale="segments")).scale["body"]
    assert by_markers["segments"] == pytest.approx(joints, rel=0.05)

    legs = bvh_result[0][0].quality
    assert legs["mean_capture_error_legs_cm"] == legs["mean_capture_error_cm"]
    other = retarget_clip(clip, segs[:1], RetargetConfig(body_scale="height"), sim=sim)[0][0].quality
    # retargeted against the height-scaled capture, the motion is closer to it than to the leg-scaled one
    assert other["mean_capture_error_cm"] < 3.0 < other["mean_capture_error_legs_cm"] < 5.0, other


def test_real_cmu_walk_under_the_whole_body_scales():
    """The CMU walk with the least-squares whole-body scales instead of the legs' (fourth
    pass of docs/results/2026-12-24-mocap-real.md): a larger scale (the short trunk pulls
    it up), 0.1 cm closer to that capture, 2-3 cm further from the leg-scaled one, no capped
    frame; the clip stays above the issue's 5 cm whatever the uniform scale."""
    import os
    from pathlib import Path

    path = Path(os.environ.get("TT_MOCAP_REAL", "/work/data/mocap_real")) / "pybvh_cmu_12_01_walk.bvh"
    if not path.is_file():
        pytest.skip(f"real capture not found at {path} (set TT_MOCAP_REAL)")
    from pipeline.mocap.ingest import read_capture
    from pipeline.mocap.retarget.cli import _whole_segment

    clip = read_capture(path)
    art = base.Artifact("mocap_clip", clip.meta, clip.arrays)
    sim = SimHumanoid()
    for how in ("segments", "rest"):
        motions, tg, _ = retarget_clip(art, [_whole_segment(art)], RetargetConfig(body_scale=how), sim=sim)
        q = motions[0].quality
        assert 1.02 < tg.scale["body"] / tg.scale["leg"] < 1.06, tg.scale
        assert 6.0 < q["mean_capture_error_cm"] < 6.6 and q["speed_capped_frames"] == 0, (how, q)
        assert q["mean_capture_error_legs_cm"] > q["mean_capture_error_cm"] + 1.5, (how, q)


def test_body_scale_bench_prints_every_scale(synth, tmp_path, capsys, monkeypatch):
    """bench/retarget_body_scale.py on a `make segment`-style folder: one row per clip and
    scale (and per sweep step), the legs' row at 1.000 x legs with the same error against
    both captures, a larger scale's motion further from the leg-scaled capture."""
    import importlib.util
    from pathlib import Path

    skel, motion, segs = synth
    clip = bvh_clip(skel, motion)
    path = mocap_clip.save(tmp_path / "clips" / "take.json", clip.meta, clip.arrays)
    segments_schema.save(tmp_path / "take.segments.json",
                         {"clip": "take", "clip_sha256": base.sha256_file(path), "fps": FPS,
                          "n_frames": clip.meta["n_frames"], "segments": segs[:1]})
    spec = importlib.util.spec_from_file_location(
        "retarget_body_scale", Path(__file__).resolve().parent.parent / "bench" / "retarget_body_scale.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    monkeypatch.setattr("sys.argv", ["retarget_body_scale.py", "--segments", str(tmp_path),
                                     "--scales", "legs,segments", "--sweep", "1.05", "--clips", "take"])
    bench.main()
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith("take")]
    assert [r[1] for r in rows] == ["legs", "segments", "1.05xlegs"], rows
    assert rows[0][2] == "1.000" and rows[0][3] == rows[0][4] and float(rows[0][3]) < 3.0, rows
    assert float(rows[2][2]) == pytest.approx(1.05) and float(rows[2][4]) > float(rows[2][3]), rows
    from pipeline.mocap.retarget import targets
    assert targets.body_scale.__name__ == "body_scale"     # the sweep put the scale back


# ----------------------------------------------------------------------------- per-chain scale

def _short_trunk_frames(sim, n=6):
    """A subject 1/0.95 the sim's size whose trunk is short and leans back (every point from
    the torso up 12 cm lower and 8 cm behind, as the CMU conversion's, scaled), knees 4 cm
    high and 5 cm forward (long shins, bent), standing on the right foot: the whole body turned about that ankle
    frame by frame (so the thigh and shin turn and the ankle stays put), the right elbow
    bending: (rest keypoints, (n, 15, 3) frames)."""
    from pipeline.mocap.retarget.maps import KEY_INDEX

    rest = sim.rest_keypoints / 0.95
    upper = [KEY_INDEX[b] for b in ("torso", "head", "right_upper_arm", "right_lower_arm", "right_hand",
                                    "left_upper_arm", "left_lower_arm", "left_hand")]
    rest[upper] += [-0.08, 0.0, -0.12]
    rest[[KEY_INDEX["right_shin"], KEY_INDEX["left_shin"]]] += [0.05, 0.0, 0.04]
    ankle = rest[KEY_INDEX["right_foot"]]
    frames = []
    for k in range(n):
        pose = rest.copy()
        elbow, hand = KEY_INDEX["right_lower_arm"], KEY_INDEX["right_hand"]
        bend = Rotation.from_euler("x", 15.0 * k, degrees=True).as_matrix()
        pose[hand] = pose[elbow] + bend @ (pose[hand] - pose[elbow])
        turn = Rotation.from_euler("zyx", [25.0 * k, 4.0 * k, -3.0 * k], degrees=True).as_matrix()
        frames.append((pose - ankle) @ turn.T + ankle)
    return rest, np.array(frames)


def test_chain_scale_puts_each_segment_at_the_sims_length(sim):
    """RetargetConfig.body_scale="chains" (targets.chain_scaled): on a capture with a known
    short, back-leaning trunk, every rebuilt segment of the trunk, neck and arms has the
    sim's length in every frame and the capture's direction; the root is where it is put;
    the pelvis and legs keep the root's scale as one chain (the capture's long shins stay
    long), so the planted ankle stays put; the trunk's ratio is the known one."""
    from pipeline.mocap.retarget.maps import KEY_INDEX
    from pipeline.mocap.retarget.source import Source
    from pipeline.mocap.retarget.targets import (CHAIN_SEGMENTS, ROOT_CHAIN, _point, chain_lengths, chain_ratios,
                                                 chain_scaled)

    rest, frames = _short_trunk_frames(sim)
    n = len(frames)
    src = Source("short_trunk", 30.0, frames, np.tile(np.eye(3), (n, 7, 1, 1)), None, "test", rest=rest)
    ratios = chain_ratios(src, frames, sim, 0.95)
    trunk_src = np.linalg.norm([-0.08, 0.0, (1.39 - 0.895) / 0.95 - 0.12])
    assert ratios["trunk"] == pytest.approx(0.495 / trunk_src, rel=1e-9)
    assert ratios["right_upper_arm"] == pytest.approx(0.95, rel=1e-9)   # the arms: only the size
    assert ratios["trunk"] > 1.15 * ratios["right_upper_arm"]           # the trunk: size and shortness
    assert all(ratios[k] == 0.95 for k in ROOT_CHAIN)
    root = 0.95 * frames[:, KEY_INDEX["pelvis"]]       # the root path scaled like the legs (about 0)
    out = chain_scaled(frames, root, ratios)
    np.testing.assert_allclose(out[:, KEY_INDEX["pelvis"]], root, atol=1e-12)
    sim_len = chain_lengths(sim.rest_keypoints[None])
    for name, a, b in CHAIN_SEGMENTS:
        vec_out, vec_src = _point(out, b) - _point(out, a), _point(frames, b) - _point(frames, a)
        if name in ROOT_CHAIN:
            np.testing.assert_allclose(vec_out, 0.95 * vec_src, atol=1e-12, err_msg=name)
            continue
        np.testing.assert_allclose(np.linalg.norm(vec_out, axis=-1), sim_len[name], atol=1e-9, err_msg=name)
        np.testing.assert_allclose(vec_out / np.linalg.norm(vec_out, axis=-1, keepdims=True),
                                   vec_src / np.linalg.norm(vec_src, axis=-1, keepdims=True), atol=1e-9, err_msg=name)
    ankle = out[:, KEY_INDEX["right_foot"]]
    np.testing.assert_allclose(ankle, np.broadcast_to(ankle[0], ankle.shape), atol=1e-12)   # planted, not sliding
    # each leg segment at the sim's own length would slide it: the thigh and shin turn
    per_segment = dict(ratios, right_thigh=sim_len["right_thigh"] / chain_lengths(rest[None])["right_thigh"],
                       right_shin=sim_len["right_shin"] / chain_lengths(rest[None])["right_shin"])
    slid = chain_scaled(frames, root, per_segment)[:, KEY_INDEX["right_foot"]]
    assert np.linalg.norm(slid - slid[0], axis=-1).max() > 0.01
    # connected: in the unturned first frame the shoulders stand the sim's trunk from the hips,
    # leaning back with the capture's trunk
    hips, shoulders = _point(out[:1], "hips")[0], _point(out[:1], "shoulders")[0]
    lean = np.arctan2(0.08, (1.39 - 0.895) / 0.95 - 0.12)
    np.testing.assert_allclose(shoulders - hips, 0.495 * np.array([-np.sin(lean), 0.0, np.cos(lean)]), atol=1e-9)


def test_chain_scale_refuses_a_segment_of_no_length(sim):
    """Two keypoints mapped onto one joint (a hand on its elbow): one line naming the clip
    and the segment, no division by zero."""
    from pipeline.mocap.retarget.maps import KEY_INDEX
    from pipeline.mocap.retarget.source import Source
    from pipeline.mocap.retarget.targets import build_targets

    rest, frames = _short_trunk_frames(sim)
    rest[KEY_INDEX["left_hand"]] = rest[KEY_INDEX["left_lower_arm"]]
    src = Source("odd_map", 30.0, frames, np.tile(np.eye(3), (len(frames), 7, 1, 1)), None, "test", rest=rest)
    with pytest.raises(RetargetError, match=r"clip 'odd_map': capture segments of no length: left_forearm"):
        build_targets(src, sim, RetargetConfig(body_scale="chains"))


def test_chain_scale_in_the_targets_and_the_report(synth, sim, bvh_result, tmp_path, capsys):
    """Through build_targets, the solve and the stage: the root path, pelvis and legs where
    the legs put them (targets and measured capture as under "legs"), the measured capture's
    arms at the sim's lengths, the ratios recorded; the quality report says which scale it
    used and keeps the same motion's error against the leg-scaled capture beside it."""
    from pipeline.mocap.retarget.maps import KEY_INDEX
    from pipeline.mocap.retarget.quality import clip_report, format_report
    from pipeline.mocap.retarget.source import map_source
    from pipeline.mocap.retarget.targets import build_targets

    skel, motion, segs = synth
    clip = bvh_clip(skel, motion)
    src = map_source(clip, sim)
    legs, chains = (build_targets(src, sim, RetargetConfig(body_scale=how)) for how in ("legs", "chains"))
    lower = [KEY_INDEX[b] for b in ("pelvis", "right_thigh", "right_shin", "right_foot",
                                    "left_thigh", "left_shin", "left_foot")]
    np.testing.assert_allclose(chains.pos[:, lower], legs.pos[:, lower], atol=1e-12)
    np.testing.assert_allclose(chains.raw[:, lower], legs.raw[:, lower], atol=1e-12)
    np.testing.assert_allclose(chains.raw_leg, legs.raw, atol=1e-12)   # the leg-scaled capture, kept
    assert np.abs(chains.raw[:, KEY_INDEX["head"]] - legs.raw[:, KEY_INDEX["head"]]).max() > 0.005
    for parent, child in (("right_upper_arm", "right_lower_arm"), ("right_lower_arm", "right_hand"),
                          ("left_upper_arm", "left_lower_arm"), ("left_lower_arm", "left_hand")):
        length = np.linalg.norm(chains.raw[:, KEY_INDEX[child]] - chains.raw[:, KEY_INDEX[parent]], axis=-1)
        np.testing.assert_allclose(length, np.linalg.norm(sim.offset[child]), atol=1e-5, err_msg=child)
    assert chains.scale["body_scale"] == "chains" and chains.scale["body"] == legs.scale["body"]
    assert chains.scale["chain_ratios"]["right_shin"] == 1.0 and chains.scale["chain_ratios"]["trunk"] != 1.0
    assert "chain_ratios" not in legs.scale and legs.raw_leg is None

    motions, tg, src2 = retarget_clip(clip, segs[:1], RetargetConfig(body_scale="chains"), sim=sim)
    report = clip_report(motions, tg, src2, 1.0)
    q = motions[0].quality
    assert report["body_scale"] == "chains" and q["mean_capture_error_cm"] < 3.0
    assert q["mean_capture_error_legs_cm"] != q["mean_capture_error_cm"]
    assert clip_report(bvh_result[0], bvh_result[1], bvh_result[2], 1.0)["body_scale"] == "legs"
    assert "vs legs" in format_report({"take": report}) and "(scale chains)" in format_report({"take": report})

    # the stage's flag: the report written says which scale
    _save_take(tmp_path, clip, segs[:1], "take.bvh")
    out = tmp_path / "motions"
    rc = retarget_main(["--clips", str(tmp_path / "clips"), "--segments", str(tmp_path / "segments"),
                        "--out", str(out), "--no-sheet", "--body-scale", "chains"])
    assert rc == 0, capsys.readouterr().err
    written = json.loads((out / "quality" / "retarget_quality.json").read_text())["clips"]["take"]
    assert written["body_scale"] == "chains" and written["scale"]["body_scale"] == "chains"
    assert written["mean_capture_error_cm"] == pytest.approx(report["mean_capture_error_cm"], abs=1e-6)


def test_real_short_trunks_under_the_chain_scale():
    """The two short-trunked CMU-skeleton walks (seventh pass of
    docs/results/2026-12-24-mocap-real.md): under 4 cm from the capture scaled per chain,
    0.2-1 cm further than under the default from the leg-scaled capture (the figure kept
    beside it), no capped frame, no foot through the floor, the default's foot skating."""
    import os
    from pathlib import Path

    root = Path(os.environ.get("TT_MOCAP_REAL", "/work/data/mocap_real"))
    if not (root / "pybvh_cmu_12_01_walk.bvh").is_file():
        pytest.skip(f"real captures not found in {root} (set TT_MOCAP_REAL)")
    from pipeline.mocap.ingest import read_capture
    from pipeline.mocap.retarget.cli import _whole_segment

    sim = SimHumanoid()
    # the default's figures on them (legs): error against the capture, skating cm / frame
    for name, legs_error, legs_skate in (("pybvh_cmu_12_01_walk", 6.54, 0.061), ("xia_neutral_01_000", 5.80, 0.048)):
        clip = read_capture(root / f"{name}.bvh")
        art = base.Artifact("mocap_clip", clip.meta, clip.arrays)
        q = retarget_clip(art, [_whole_segment(art)], RetargetConfig(body_scale="chains"), sim=sim)[0][0].quality
        assert q["mean_capture_error_cm"] < 4.0, (name, q)
        assert legs_error + 0.2 < q["mean_capture_error_legs_cm"] < legs_error + 1.0, (name, q)
        assert q["speed_capped_frames"] == 0 and q["max_floor_penetration_cm"] < 0.5, (name, q)
        assert abs(q["foot_skating_cm_per_frame"] - legs_skate) < 0.005, (name, q)
