"""CAST-style cluster marker sets (pipeline/mocap/retarget/clusters.py).

A synthetic capture written with the project's own C3D writer and read back by the
ingest: rigid 4-marker plates on the thighs, shanks, upper arms and forearms, the joint
landmarks (knee, ankle, elbow, wrist, finger) seen only in the first 0.25 s (the static
stretch), 1 mm marker noise everywhere. The landmarks rebuilt from the clusters are
compared with the truth in mm, and the retargeted joint centres with those of the full
Plug-in-Gait set; then a separate T-pose static trial, and a real capture's arm plates
(Kinetics Toolkit's wheelchair racing trials, skipped without the files).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from data_schemas import base
from pipeline.fixtures.c3d_writer import MARKER_LABELS, marker_trajectories, write_c3d
from pipeline.fixtures.skeleton import Skeleton
from pipeline.fixtures.strokes import StrokeSynthesizer
from pipeline.mocap.c3d import read_c3d
from pipeline.mocap.retarget import clusters
from pipeline.mocap.retarget.clip import retarget_clip
from pipeline.mocap.retarget.config import RetargetError
from pipeline.mocap.retarget.maps import KEY_INDEX
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid
from pipeline.mocap.retarget.source import map_source

FPS = 120
STATIC_FRAMES = 30                       # 0.25 s with the landmarks on
NOISE_M = 0.001
LANDMARKS = [f"{s}{n}" for s in "LR" for n in ("KNE", "ANK", "ELB", "WRA", "WRB", "FIN")]
WANDS = [f"{s}{n}" for s in "LR" for n in ("THI", "TIB", "UPA", "FRM")]
# cluster -> (segment joint, its child, the plate's offset from the bone's midpoint in the
# T-pose, m; left side, mirrored in y for the right)
PLATES = {"TH": ("UpLeg", "Leg", (0.02, 0.07, 0.0)), "SK": ("Leg", "Foot", (0.03, 0.06, 0.0)),
          "UA": ("Arm", "ForeArm", (0.0, 0.0, 0.05)), "FA": ("ForeArm", "Hand", (0.02, 0.0, 0.04))}
CORNERS = ((0.04, 0.03), (0.04, -0.03), (-0.04, 0.03), (-0.03, -0.035))   # an irregular plate


def _plate_markers(skel, motion):
    """Cluster markers (N, 4 per plate, 3) rigid on their segments, and their names."""
    names, out = [], []
    for side, S in (("Left", "L"), ("Right", "R")):
        sgn = 1.0 if side == "Left" else -1.0
        for code, (joint, child, (ox, oy, oz)) in PLATES.items():
            j, c = skel.index[side + joint], skel.index[side + child]
            a, b = skel.rest_positions[j], skel.rest_positions[c]
            along = (b - a) / np.linalg.norm(b - a)
            centre = 0.5 * (a + b) + np.array([ox, sgn * oy, oz])
            side_axis = np.cross(along, [0.0, 0.0, 1.0]) if abs(along[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
            side_axis /= np.linalg.norm(side_axis)
            for k, (u, v) in enumerate(CORNERS):
                off = centre + u * along + v * side_axis - skel.rest_positions[j]
                out.append(motion.world_pos[:, j] + motion.world_rot[:, j] @ off)
                names.append(f"{S}{code}{k + 1}")
    return np.stack(out, axis=1), names


@pytest.fixture(scope="module")
def cast(tmp_path_factory):
    """(skeleton, motion, segments, truth markers {name: (N, 3)}, CAST clip, full PiG clip)."""
    skel = Skeleton(1.75)
    motion = StrokeSynthesizer(skel, np.random.default_rng([3, 0, 0])).build_clip(["forehand_drive"], FPS)
    n = len(motion.time)
    pig = marker_trajectories(skel, motion.world_pos, motion.world_rot)
    truth = {name: pig[:, i].copy() for i, name in enumerate(MARKER_LABELS)}
    plates, plate_names = _plate_markers(skel, motion)
    keep = [i for i, name in enumerate(MARKER_LABELS) if name not in WANDS]
    labels = [MARKER_LABELS[i] for i in keep] + plate_names
    pts = np.concatenate([pig[:, keep], plates], axis=1)
    pts = pts + np.random.default_rng(0).normal(0.0, NOISE_M, pts.shape)
    for name in LANDMARKS:                       # the joint landmarks: static stretch only
        pts[STATIC_FRAMES:, labels.index(name)] = np.nan
    folder = tmp_path_factory.mktemp("cast")
    write_c3d(str(folder / "cast_trial.c3d"), labels, pts, FPS)
    read = read_c3d(folder / "cast_trial.c3d")
    clip = base.Artifact("mocap_clip", read.meta, read.arrays)
    full = base.Artifact("mocap_clip", {**read.meta, "clip": "pig", "marker_names": list(MARKER_LABELS)},
                         {"marker_positions": pig.astype(np.float32)})
    seg = [{"index": 0, "skill": "forehand_drive", "start_frame": 0, "end_frame": n - 1}]
    return skel, motion, seg, truth, clip, full


def test_clusters_found_by_name_and_geometry(cast):
    *_, clip, _ = cast
    m = {n: clip.arrays["marker_positions"][:, i].astype(float) for i, n in enumerate(clip.meta["marker_names"])}
    found = clusters.find_clusters(m)
    assert set(found) == {(s, seg) for s in "LR" for seg in ("thigh", "shank", "upper_arm", "forearm")}
    assert all(clusters.rigid_members(m, names) == names for names in found.values())
    # Plug-in-Gait's single wand markers (RTHI, RTIB) and landmarks are no clusters
    assert clusters.find_clusters({"RTHI": 0, "RTIB": 0, "RKNE": 0, "RTH1": 0, "RTH2": 0}) == {}
    assert set(clusters.find_clusters({"R_TH_1": 0, "R_TH_2": 0, "R_TH_3": 0, "LSK1": 0})) == {("R", "thigh")}


def test_landmarks_rebuilt_from_clusters_in_mm(cast):
    """Knee, ankle, elbow and wrist landmarks, placed by their clusters over the whole
    trial after the 0.25 s static stretch, within a few mm of the truth under 1 mm noise."""
    *_, truth, clip, _ = cast
    m = {n: clip.arrays["marker_positions"][:, i].astype(float) for i, n in enumerate(clip.meta["marker_names"])}
    rebuilt, notes, used = clusters.rebuild_landmarks(m)
    assert len(used) == 8 and len(notes) == len(LANDMARKS)
    errors = {}
    for name in [n for n in LANDMARKS if not n.endswith("FIN")]:   # FIN rides on the hand, past the wrist
        err = np.linalg.norm(rebuilt[name][STATIC_FRAMES:] - truth[name][STATIC_FRAMES:], axis=-1) * 1000
        assert np.isfinite(err).all()
        errors[name] = (err.mean(), err.max())
    # 1 mm noise on plates 8 x 6 cm, 15-25 cm from the landmark: measured 2.3-3.3 mm mean, 6-10 max
    assert max(e[0] for e in errors.values()) < 4.0, errors     # mm, mean over the dynamic frames
    assert max(e[1] for e in errors.values()) < 12.0, errors    # mm, worst frame
    # a linear fill or a held edge would be off by the motion itself: centimetres
    held = np.linalg.norm(truth["RWRA"][STATIC_FRAMES:] - truth["RWRA"][STATIC_FRAMES - 1], axis=-1)
    assert held.max() > 0.2


def test_cast_clip_retargets_with_pig_joint_centres(cast):
    """Joint centres (the keypoints the IK follows) from the CAST clip within mm of those
    from the full Plug-in-Gait markers, and the retargeted motion as close to the capture."""
    skel, motion, seg, truth, clip, full = cast
    sim = SimHumanoid()
    src_cast, src_full = map_source(clip, sim), map_source(full, sim)
    assert "from RTH1/RTH2/RTH3/RTH4" in src_cast.map_name
    for body in ("right_shin", "left_shin", "right_foot", "left_foot", "right_lower_arm", "left_lower_arm",
                 "right_hand", "left_hand"):
        i = KEY_INDEX[body]
        err = np.linalg.norm(src_cast.pos[:, i] - src_full.pos[:, i], axis=-1) * 1000
        assert err.mean() < 4.0 and err.max() < 12.0, (body, err.mean(), err.max())
    # and against the skeleton's own joint centres: the Plug-in-Gait model's error, no more
    for body, joint in (("right_shin", "RightLeg"), ("right_lower_arm", "RightForeArm")):
        i, j = KEY_INDEX[body], skel.index[joint]
        cast_err = np.linalg.norm(src_cast.pos[:, i] - motion.world_pos[:, j], axis=-1).mean() * 1000
        full_err = np.linalg.norm(src_full.pos[:, i] - motion.world_pos[:, j], axis=-1).mean() * 1000
        assert cast_err < full_err + 3.0, (body, cast_err, full_err)
    motions, _, _ = retarget_clip(clip, seg, sim=sim)
    reference, _, _ = retarget_clip(full, seg, sim=sim)
    q, r = motions[0].quality, reference[0].quality
    assert q["mean_capture_error_cm"] < r["mean_capture_error_cm"] + 0.3, (q["mean_capture_error_cm"], r)
    assert q["joint_limit_violations"] == 0 and q["max_floor_penetration_cm"] < 0.3


def test_landmark_never_seen_names_the_bodies(cast):
    """Bad input: a knee landmark never recorded (no static stretch): the clip is refused
    with the bodies that have no markers and the clusters that were found."""
    *_, clip, _ = cast
    arrays = {"marker_positions": clip.arrays["marker_positions"].copy()}
    arrays["marker_positions"][:, clip.meta["marker_names"].index("RKNE")] = np.nan
    bad = base.Artifact("mocap_clip", clip.meta, arrays)
    with pytest.raises(RetargetError, match=r"no markers for sim bod.*right_shin.*missing RKNE.*the R thigh cluster \(RTH1/RTH2/RTH3/RTH4\) "
                       r"places RKNE only once seen with it$"):
        map_source(bad, SimHumanoid())


def test_non_rigid_or_collinear_markers_are_no_cluster():
    """Bad input: a 'cluster' whose marker slides on the skin loses that marker; three
    markers on a line, or two left, are no cluster at all."""
    rng = np.random.default_rng(1)
    n = 200
    t = np.linspace(0, 2 * np.pi, n)
    rot = np.stack([np.stack([np.cos(t), -np.sin(t), 0 * t], -1), np.stack([np.sin(t), np.cos(t), 0 * t], -1),
                    np.tile([0.0, 0.0, 1.0], (n, 1))], axis=1)
    shape = np.array([[0.04, 0.03, 0.0], [0.04, -0.03, 0.0], [-0.04, 0.03, 0.01], [-0.03, -0.03, 0.0]])
    pts = np.einsum("nij,kj->nki", rot, shape) + rng.normal(0, 0.0005, (n, 4, 3))
    m = {f"RSK{k + 1}": pts[:, k] for k in range(4)}
    assert clusters.rigid_members(m, sorted(m)) == ["RSK1", "RSK2", "RSK3", "RSK4"]
    m["RSK3"] = m["RSK3"] + np.outer(np.sin(3 * t), [0.03, 0.0, 0.0])     # slides 3 cm on the skin
    assert clusters.rigid_members(m, sorted(m)) == ["RSK1", "RSK2", "RSK4"]
    line = {f"RUA{k}": np.outer(np.ones(n), [0.05 * k, 0.0, 0.0]) + np.outer(t, [0, 0, 0.01]) for k in range(3)}
    assert clusters.rigid_members(line, sorted(line)) == []
    rebuilt, notes, used = clusters.rebuild_landmarks({**line, "RELB": np.full((n, 3), np.nan)})
    assert used == {} and "not a rigid cluster" in notes[0]
    R, t_, ok = clusters.kabsch(shape, pts, np.isfinite(pts).all(-1) & (np.arange(4) < 2))
    assert not ok.any()                                                     # two markers give no pose


def test_cast_clip_segments_like_the_full_set(cast):
    """The segment stage reads the wrist through the forearm cluster too: the CAST clip's
    stroke is found, with the skill and the contact time of the full marker set's."""
    from pipeline.mocap.segment import segment_clip

    skel, motion, seg, truth, clip, full = cast
    mine, ref = segment_clip(clip.meta, clip.arrays), segment_clip(full.meta, full.arrays)
    assert [s.skill for s in mine] == [s.skill for s in ref] == ["forehand_drive"]
    assert abs(mine[0].contact - ref[0].contact) < 0.02
    assert abs(mine[0].contact - motion.strokes[0].contact) < 0.05


def _tpose_trial(skel, frames=60, noise=NOISE_M, seed=5):
    """A static calibration trial: the subject in the T-pose, every marker on, 1 mm noise."""
    from types import SimpleNamespace

    pose = SimpleNamespace(world_pos=np.repeat(skel.rest_positions[None], frames, axis=0),
                           world_rot=np.repeat(np.eye(3)[None, None], frames, axis=0).repeat(len(skel.names), axis=1))
    pig = marker_trajectories(skel, pose.world_pos, pose.world_rot)
    plates, plate_names = _plate_markers(skel, pose)
    keep = [i for i, name in enumerate(MARKER_LABELS) if name not in WANDS]
    labels = [MARKER_LABELS[i] for i in keep] + plate_names
    pts = np.concatenate([pig[:, keep], plates], axis=1)
    return labels, pts + np.random.default_rng(seed).normal(0.0, noise, pts.shape)


def _without_landmarks(clip):
    """The trial as a lab exports it after a static calibration: no landmark labels at all."""
    names = clip.meta["marker_names"]
    keep = [i for i, n in enumerate(names) if n not in LANDMARKS]
    meta = {**clip.meta, "marker_names": [names[i] for i in keep], "clip": "sub01_drive"}
    return base.Artifact("mocap_clip", meta, {"marker_positions": clip.arrays["marker_positions"][:, keep]})


def test_landmarks_from_a_static_trial_in_mm(cast):
    """A trial without any landmark labels, calibrated on a separate T-pose static trial:
    the landmarks are added in every frame within a few mm of the truth."""
    skel, motion, seg, truth, clip, _ = cast
    dynamic = _without_landmarks(clip)
    labels, pts = _tpose_trial(skel)
    m = {n: dynamic.arrays["marker_positions"][:, i].astype(float) for i, n in enumerate(dynamic.meta["marker_names"])}
    alone, notes_alone, _ = clusters.rebuild_landmarks(m)
    assert not any(name in alone for name in LANDMARKS) and not notes_alone
    rebuilt, notes, used = clusters.rebuild_landmarks(m, {n: pts[:, i] for i, n in enumerate(labels)})
    assert len(used) == 8 and all("0 + static 60 calibration frames" in note for note in notes), notes
    errors = {name: np.linalg.norm(rebuilt[name] - truth[name], axis=-1) * 1000
              for name in LANDMARKS if not name.endswith("FIN")}
    assert max(e.mean() for e in errors.values()) < 4.0, {k: e.mean() for k, e in errors.items()}
    assert max(e.max() for e in errors.values()) < 12.0, {k: e.max() for k, e in errors.items()}


def test_static_trial_paired_in_a_batch(cast, tmp_path):
    """The retarget stage pairs a trial with the static trial of its marker set in the same
    run (`sub01_static` for `sub01_drive`), records it among the motion's inputs and notes
    it in the map; without the static trial the trial is refused naming its bodies."""
    from data_schemas import mocap_clip, segments as segments_schema
    from pipeline.mocap.retarget.cli import run

    skel, motion, seg, truth, clip, _ = cast
    dynamic = _without_landmarks(clip)
    labels, pts = _tpose_trial(skel)
    static_meta = {**dynamic.meta, "clip": "sub01_static", "n_frames": len(pts), "marker_names": labels,
                   "gaps": [], "events": []}
    clips_dir, segs_dir = tmp_path / "clips", tmp_path / "segments"
    path = mocap_clip.save(clips_dir / "sub01_drive.c3d.json", dynamic.meta, dynamic.arrays)
    s = motion.strokes[0]
    stroke = {"index": 0, "skill": s.skill, "skill_index": 0, "start": s.start, "end": s.end,
              "start_frame": int(round(s.start * FPS)), "end_frame": int(round(s.end * FPS)),
              "label_source": "manual", "confidence": 1.0, "contact": s.contact}
    segments_schema.save(segs_dir / "sub01_drive.c3d.json", {"clip": "sub01_drive", "clip_sha256": base.sha256_file(path),
                                                             "fps": FPS, "n_frames": dynamic.meta["n_frames"],
                                                             "segments": [stroke]})
    alone = run(clips_dir, segs_dir, tmp_path / "alone", sheets=False)
    assert not alone["report"] and len(alone["errors"]) == 1
    assert "no markers for sim bodies right_lower_arm" in alone["errors"][0] and "sub01_drive" in alone["errors"][0]
    static_path = mocap_clip.save(clips_dir / "sub01_static.c3d.json", static_meta,
                                  {"marker_positions": pts.astype(np.float32)})
    result = run(clips_dir, segs_dir, tmp_path / "motions", sheets=False)
    assert result["errors"] == [] and result["no_strokes"] == ["sub01_static"]
    report = result["report"]["sub01_drive"]
    assert "static trial sub01_static" in report["map"] and report["mean_capture_error_cm"] < 3.5, report
    motion_file = next((tmp_path / "motions" / "motions").glob("sub01_drive_*.json"))
    inputs = [r["path"] for r in base.load(motion_file, "reference_motion").inputs]
    assert str(static_path) in inputs or any(p.endswith("sub01_static.c3d.json") for p in inputs), inputs


CAST_REAL = Path(os.environ.get("TT_MOCAP_CAST", "/work/data/mocap_cast"))


def _real(name):
    path = CAST_REAL / f"{name}.c3d"
    if not path.is_file():
        pytest.skip(f"real capture not found at {path} (set TT_MOCAP_CAST)")
    clip = read_c3d(path)
    pts = clip.arrays["marker_positions"].astype(float)
    return clip, {n: pts[:, i] for i, n in enumerate(clip.meta["marker_names"])}


def test_real_arm_clusters_rebuild_the_epicondyle():
    """Kinetics Toolkit's wheelchair racing capture (3-marker plates ArmR1-3, ForearmR1-3 ...,
    a static and a propulsion trial): the clusters are found by name and kept as rigid;
    the lateral epicondyle marker, hidden in the propulsion trial and rebuilt from the
    upper-arm cluster, lands 11 mm (calibrated on the trial's own first 50 frames) and
    22-28 mm (on the static trial) from where it was measured: the skin over the
    epicondyle moves relative to the arm plate (its distances to the plate markers differ
    by 2-10 mm between the trials and vary 3 mm within one)."""
    _, static = _real("kinematics_racing_static")
    clip, dynamic = _real("kinematics_racing_propulsion")
    found = clusters.find_clusters({k.upper(): v for k, v in dynamic.items()})
    assert set(found) == {(s, seg) for s in "LR" for seg in ("upper_arm", "forearm")}
    m = {k.upper(): v for k, v in dynamic.items()}
    assert all(clusters.rigid_members(m, names) == names for names in found.values())
    for landmark in ("LateralEpicondyleR", "LateralEpicondyleL"):
        truth = dynamic[landmark]
        own = dict(dynamic)
        own[landmark] = truth.copy()
        own[landmark][50:] = np.nan
        rebuilt, notes, _ = clusters.rebuild_landmarks(own)
        err_own = np.linalg.norm(rebuilt[landmark.upper()][50:] - truth[50:], axis=-1) * 1000
        hidden = {k: v for k, v in dynamic.items() if k != landmark}
        rebuilt, notes, _ = clusters.rebuild_landmarks(hidden, static)
        assert any("static 700 calibration frames" in n for n in notes), notes
        err_static = np.linalg.norm(rebuilt[landmark.upper()] - truth, axis=-1) * 1000
        assert err_own.mean() < 15.0 and err_static.mean() < 35.0, (landmark, err_own.mean(), err_static.mean())
    # an upper body on a wheelchair: no pelvis or leg markers, refused naming the bodies
    with pytest.raises(RetargetError, match="no markers for sim bodies pelvis"):
        map_source(base.Artifact("mocap_clip", clip.meta, clip.arrays), SimHumanoid())


def test_landmark_on_another_segment_is_not_rebuilt(cast):
    """Bad input: markers named like a thigh cluster but riding on another segment (a hand
    set's thumb markers RTH1-4, here the forearm plate renamed): the knee landmark does not
    move with them (seen every 20th frame, through the stroke), so it is not placed by them,
    and the note says why. (In a still stretch alone no check can tell.)"""
    *_, truth, clip, _ = cast
    m = {n: clip.arrays["marker_positions"][:, i].astype(float) for i, n in enumerate(clip.meta["marker_names"])}
    for k in range(1, 5):
        m[f"RTH{k}"] = m.pop(f"RFA{k}")
    seen = np.arange(len(truth["RKNE"])) % 20 == 0
    m["RKNE"] = np.where(seen[:, None], truth["RKNE"], np.nan)
    rebuilt, notes, used = clusters.rebuild_landmarks(m)
    assert used["R thigh"] == ["RTH1", "RTH2", "RTH3", "RTH4"]          # rigid: a cluster all the same
    assert np.isnan(rebuilt["RKNE"][~seen]).all()
    assert any(n.startswith("RKNE does not move with RTH1/RTH2/RTH3/RTH4") for n in notes), notes
    assert not np.isnan(rebuilt["LKNE"]).any()                          # the genuine one still is
