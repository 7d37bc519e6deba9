"""Mocap ingest: BVH and C3D readers, unit/up detection, gap filling, events, bad input, batch CLI."""
from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import ezc3d
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data_schemas import mocap_clip
from pipeline.fixtures.c3d_writer import MARKER_LABELS, write_c3d
from pipeline.fixtures.mocap import generate_mocap_fixtures
from pipeline.mocap import MocapError, read_bvh, read_c3d
from pipeline.mocap.c3d import MAX_GAP_S
from pipeline.mocap.ingest import main as ingest_main
from pipeline.mocap.skeleton_maps import CANONICAL_JOINTS, resolve_joints, resolve_markers

def _truth(folder: Path, name="mocap_00"):
    truth = json.loads((folder / f"{name}.truth.json").read_text())
    with np.load(folder / f"{name}.truth.npz") as z:
        return truth, {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def c3d_pair(tmp_path_factory):
    """The same motion as C3D with occlusion gaps and without (same seed, gaps off)."""
    gapped = tmp_path_factory.mktemp("c3d_gaps")
    clean = tmp_path_factory.mktemp("c3d_clean")
    for out, gaps in ((gapped, True), (clean, False)):
        generate_mocap_fixtures(out, seed=5, n_clips=1, strokes_per_clip=5, formats=("c3d",), gaps=gaps)
    return gapped, clean


# ----------------------------------------------------------------------------- BVH


def _rename(text: str, scheme: str) -> str:
    """Rewrite the fixture's Vicon joint names in another convention's style."""
    if scheme == "mixamo":
        return re.sub(r"^(\s*(?:ROOT|JOINT)\s+)(\S+)", r"\1mixamorig:\2", text, flags=re.M)
    if scheme == "cmu":  # CMU: Neck1 for the neck, no leading zero in the frame time
        text = re.sub(r"(JOINT\s+)Neck\b", r"\1Neck1", text)
        return re.sub(r"Frame Time: 0\.", "Frame Time: .", text)
    return text


@pytest.mark.parametrize("order,scheme,units", [("ZXY", "vicon", "cm"), ("XYZ", "mixamo", "m"),
                                                ("ZYX", "cmu", "in")])
def test_bvh_orders_names_units(tmp_path, order, scheme, units):
    generate_mocap_fixtures(tmp_path, seed=2, n_clips=1, strokes_per_clip=5, formats=("bvh",),
                            bvh_channel_order=order, bvh_units=units)
    truth, arrays = _truth(tmp_path)
    src = tmp_path / "mocap_00.bvh"
    src.write_text(_rename(src.read_text(), scheme))
    clip = read_bvh(src)
    meta, pos = clip.meta, clip.arrays["joint_positions"]
    assert meta["fps"] == 120 and meta["n_frames"] == truth["n_frames"]
    assert meta["source_units"] == units and meta["source_up_axis"] == "y"
    assert meta["dropped_reference_frame"] is False
    assert abs(meta["source_height_m"] - 1.75) < 0.1
    found = resolve_joints(meta["joint_names"])
    assert set(found) == set(CANONICAL_JOINTS)
    names = [str(n) for n in arrays["joint_names"]]
    # joint order follows the file, which is the fixture's order: compare position by position
    assert np.abs(pos - arrays["joint_pos"]).max() < 1e-4
    assert meta["joint_names"][found["r_hand"]].endswith("RightHand")
    assert names[found["hips"]] == "Hips"
    # orientations: the hand End Site rides on the hand rotation (it sits 4 mm short
    # of the paddle centre in the fixture skeleton)
    hand = found["r_hand"]
    end = next(e["offset"] for e in meta["end_sites"] if e["parent"] == meta["joint_names"][hand])
    q = clip.arrays["joint_rotations"][:, hand]
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
    tip = pos[:, hand] + Rotation.from_quat(q, scalar_first=True).apply(end)
    assert np.abs(tip - arrays["paddle_pos"]).max() < 0.006
    assert (np.sum(q[1:] * q[:-1], axis=1) > 0).all()   # sign-continuous


def test_bvh_units_flag_and_fps(tmp_path):
    generate_mocap_fixtures(tmp_path, seed=2, n_clips=1, strokes_per_clip=5, formats=("bvh",),
                            bvh_units="m", fps=100)
    truth, arrays = _truth(tmp_path)
    clip = read_bvh(tmp_path / "mocap_00.bvh", units="cm")   # a flag wins over detection
    assert clip.meta["source_units"] == "cm" and clip.meta["fps"] == 100
    assert np.abs(clip.arrays["joint_positions"] - 0.01 * arrays["joint_pos"]).max() < 1e-5


def test_bvh_reference_frame_dropped(tmp_path):
    """A T-pose reference frame put in front of a stroke clip (as CMU files have one) is dropped."""
    generate_mocap_fixtures(tmp_path, seed=3, n_clips=1, strokes_per_clip=5, formats=("bvh",))
    truth, arrays = _truth(tmp_path)
    src = tmp_path / "mocap_00.bvh"
    lines = src.read_text().splitlines()
    m = lines.index("MOTION")
    first = lines[m + 3].split()
    tpose = " ".join(first[:3] + ["0"] * (len(first) - 3))
    lines[m + 1] = f"Frames: {truth['n_frames'] + 1}"
    src.write_text("\n".join(lines[:m + 3] + [tpose] + lines[m + 3:]) + "\n")
    clip = read_bvh(src)
    assert clip.meta["dropped_reference_frame"] is True and clip.meta["n_frames"] == truth["n_frames"]
    assert np.abs(clip.arrays["joint_positions"] - arrays["joint_pos"]).max() < 1e-4
    assert read_bvh(src, reference_frame="keep").meta["n_frames"] == truth["n_frames"] + 1


def _small_bvh(channels_root="Xposition Yposition Zposition Zrotation Xrotation Yrotation",
               channels_arm="Xposition Yposition Zposition Yrotation", frames=None, frame_time="0.04"):
    frames = frames if frames is not None else ["0 90 0 0 0 0 10 50 0 90", "1 90 0 90 0 0 10 50 0 0"]
    return "\n".join([
        "HIERARCHY", "ROOT Hips", "{", "  OFFSET 0 0 0", f"  CHANNELS 6 {channels_root}",
        "  JOINT Head", "  {", "    OFFSET 0 80 0", "    CHANNELS 0", "    End Site", "    {",
        "      OFFSET 0 20 0", "    }", "  }",
        "  JOINT LeftFoot {", "    OFFSET 10 -90 0", "    CHANNELS 0", "    End Site {",
        "      OFFSET 0 0 5 }", "  }",
        "  JOINT RightArm", "  {", "    OFFSET -20 50 0", f"    CHANNELS 4 {channels_arm}",
        "    End Site", "    {", "      OFFSET -30 0 0", "    }", "  }", "}",
        "MOTION", f"Frames: {len(frames)}", f"Frame Time: {frame_time}", *frames, ""])


def test_bvh_channel_subsets_and_position_channels(tmp_path):
    """Any order, any subset, position channels on a non-root joint (replacing its OFFSET)."""
    path = tmp_path / "small.bvh"
    path.write_text(_small_bvh())
    clip = read_bvh(path, reference_frame="keep")
    meta, pos = clip.meta, clip.arrays["joint_positions"]
    assert meta["fps"] == 25 and meta["n_frames"] == 2 and meta["source_units"] == "cm"
    assert meta["joint_names"] == ["Hips", "Head", "LeftFoot", "RightArm"]
    assert meta["parents"] == [-1, 0, 0, 0]
    # BVH (X, Y, Z) -> table (Z, X, Y), cm -> m. Frame 0: root at (0, 90, 0), no rotation;
    # the arm's position channels (10, 50, 0) replace its offset (-20, 50, 0).
    assert np.allclose(pos[0, 0], [0, 0, 0.9], atol=1e-6)
    assert np.allclose(pos[0, 3], [0, 0.1, 1.4], atol=1e-6)
    # Frame 1: root rotated 90 deg about BVH Z: BVH (x, y) -> (-y, x); root moved to X = 1.
    # The head offset (0, 80, 0) becomes (-80, 0, 0): head at BVH (-79, 90, 0).
    assert np.allclose(pos[1, 1], [0, -0.79, 0.9], atol=1e-6)
    # Orientations: the rest pose maps to identity; frame 1 root is 90 deg about table +y
    # (BVH Z is table x... BVH Z -> table x): check via rotating the BVH X axis.
    q = clip.arrays["joint_rotations"]
    assert np.allclose(np.abs(q[0, 0]), [1, 0, 0, 0], atol=1e-6)
    r = Rotation.from_quat(q[1, 0], scalar_first=True)
    assert np.allclose(r.apply([0, 1, 0]), [0, 0, 1], atol=1e-6)   # BVH X (table y) -> BVH Y (table z)


def test_bvh_z_up_detected(tmp_path):
    """A Z-up export (some Blender / Motion Builder settings): detected, no axis change."""
    text = _small_bvh(frames=["0 0 90 0 0 0 10 0 50 0"])
    # swap the Y and Z components of every OFFSET: the same skeleton standing along Z
    text = re.sub(r"OFFSET (\S+) (\S+) (\S+)", r"OFFSET \1 \3 \2", text)
    path = tmp_path / "zup.bvh"
    path.write_text(text)
    clip = read_bvh(path)
    assert clip.meta["source_up_axis"] == "z" and clip.meta["source_units"] == "cm"
    pos = clip.arrays["joint_positions"][0]
    assert np.allclose(pos[0], [0, 0, 0.9]) and np.allclose(pos[1], [0, 0, 1.7])   # hips, head
    assert np.allclose(pos[3], [0.1, 0, 1.4])   # the arm's position channels replace its offset


def test_bvh_real_cmu(real_bvh):
    """The real CMU conversion: .0083333 frame time, CMU unit, reference frame 0 dropped."""
    clip = read_bvh(real_bvh)
    meta, pos = clip.meta, clip.arrays["joint_positions"]
    assert meta["fps"] == 120
    assert meta["dropped_reference_frame"] is True and meta["n_frames"] == 2751
    assert len(meta["joint_names"]) == 31 and len(meta["end_sites"]) == 7
    assert meta["source_units"] == "cmu" and meta["source_up_axis"] == "y"
    assert 1.3 < meta["source_height_m"] < 2.0
    found = resolve_joints(meta["joint_names"])
    assert {"hips", "head", "r_hand", "l_foot", "r_toe", "chest"} <= set(found)
    assert 0.0 < np.percentile(pos[:, found["l_foot"], 2], 5) < 0.2    # feet near the floor, z up
    stature = np.median(pos[:, found["head"], 2] - pos[:, found["l_foot"], 2])
    assert 1.2 < stature < 1.9
    assert read_bvh(real_bvh, reference_frame="keep").meta["n_frames"] == 2752


# ----------------------------------------------------------------------------- C3D


def test_c3d_gaps_and_events(c3d_pair):
    gapped, clean = c3d_pair
    truth, _ = _truth(gapped)
    a = read_c3d(gapped / "mocap_00.c3d")
    b = read_c3d(clean / "mocap_00.c3d")
    meta = a.meta
    assert meta["fps"] == 120 and meta["source_units"] == "mm" and meta["n_frames"] == truth["n_frames"]
    assert meta["marker_names"] == list(MARKER_LABELS)
    assert b.meta["gaps"] == [] and not np.isnan(b.arrays["marker_positions"]).any()
    # every generated gap is recorded (truth end_frame is exclusive, ours inclusive)
    want = [(g["marker"], g["start_frame"], g["end_frame"] - 1) for g in truth["gaps"]]
    assert [(g["marker"], g["start_frame"], g["end_frame"]) for g in meta["gaps"]] == want
    pa, pb = a.arrays["marker_positions"], b.arrays["marker_positions"]
    max_len = int(MAX_GAP_S * 120)
    assert {g["filled"] for g in meta["gaps"]} == {True, False}
    cubic_err, linear_err = [], []
    for g in meta["gaps"]:
        m = meta["marker_names"].index(g["marker"])
        span = slice(g["start_frame"], g["end_frame"] + 1)
        length = g["end_frame"] - g["start_frame"] + 1
        assert g["filled"] == (length <= max_len)
        if g["filled"]:
            s0, s1 = g["start_frame"] - 1, g["end_frame"] + 1
            t = np.arange(s0 + 1, s1)
            line = np.stack([np.interp(t, [s0, s1], pb[[s0, s1], m, c]) for c in range(3)], axis=1)
            cubic_err.append(np.abs(pa[span, m] - pb[span, m]).max())
            linear_err.append(np.abs(line - pb[span, m]).max())
            assert cubic_err[-1] < 0.01   # within 1 cm even on a swinging wrist
        else:
            assert np.isnan(pa[span, m]).all()
    assert sum(cubic_err) < 0.5 * sum(linear_err)   # why cubic: it beats a straight line
    untouched = np.ones(pa.shape[:2], bool)
    for g in meta["gaps"]:
        untouched[g["start_frame"]:g["end_frame"] + 1, meta["marker_names"].index(g["marker"])] = False
    assert np.array_equal(pa[untouched], pb[untouched])
    # events: start / contact / end per stroke, labelled with the skill
    events = meta["events"]
    assert len(events) == 3 * len(truth["strokes"])
    for s, trio in zip(truth["strokes"], zip(*[iter(events)] * 3)):
        assert [e["description"] for e in trio] == ["start", "contact", "end"]
        assert all(e["label"] == s["skill"] and e["context"] == "Right" for e in trio)
        assert np.allclose([e["time"] for e in trio], [s["start"], s["contact"], s["end"]], atol=1e-5)
    found = resolve_markers(meta["marker_names"])
    assert len(found["paddle"]) == 5 and "hips" in found


def test_c3d_units_and_labels(tmp_path):
    pts = np.random.default_rng(0).normal(size=(20, 3, 3))
    path = tmp_path / "lab.c3d"
    write_c3d(str(path), ["  LASI ", "player:RASI", "PAD_TOP"], pts / 1000.0, fps=250)  # numbers = pts
    c = ezc3d.c3d(str(path))
    c["parameters"]["POINT"]["UNITS"]["value"] = ["m"]
    c.write(str(path))
    clip = read_c3d(path)
    assert clip.meta["fps"] == 250 and clip.meta["source_units"] == "m"
    assert clip.meta["marker_names"] == ["LASI", "player:RASI", "PAD_TOP"]
    assert np.allclose(clip.arrays["marker_positions"], pts, atol=1e-5)
    assert read_c3d(path, units="mm").meta["source_unit_scale"] == 0.001


def test_c3d_with_analog_channels(tmp_path):
    """Analog data (force plates, EMG) is allowed and ignored; the size check counts it."""
    n = 50
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ["LASI", "RASI"]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [1000.0]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ["Fz", "EMG1", "EMG2"]
    pts = np.ones((4, 2, n))
    pts[:3] = np.random.default_rng(1).normal(size=(3, 2, n)) * 100.0
    c["data"]["points"] = pts
    c["data"]["analogs"] = np.random.default_rng(2).normal(size=(1, 3, 10 * n))
    path = tmp_path / "analog.c3d"
    c.write(str(path))
    clip = read_c3d(path, units="mm")
    assert clip.meta["n_frames"] == n and clip.meta["fps"] == 100
    assert np.allclose(clip.arrays["marker_positions"], np.transpose(pts[:3], (2, 1, 0)) / 1000.0, atol=1e-6)
    cut = tmp_path / "analog_cut.c3d"
    data = path.read_bytes()
    cut.write_bytes(data[:len(data) - 3 * 4 * 10 * 20])   # lose 20 frames of analog samples
    with pytest.raises(MocapError, match="truncated"):
        read_c3d(cut, units="mm")


# ----------------------------------------------------------------------------- bad input


def _bad_bvh_cases(good: str) -> dict[str, tuple[str, str]]:
    lines = good.splitlines()
    motion = lines.index("MOTION")
    row = motion + 3
    cut_row = lines[:row + 1] + [" ".join(lines[row + 1].split()[:5])]
    fewer = list(lines)
    fewer[row] = " ".join(fewer[row].split()[:-1])
    nan = list(lines)
    nan[row + 1] = nan[row + 1].replace(nan[row + 1].split()[3], "nan", 1)
    word = list(lines)
    word[row] = word[row].replace(word[row].split()[2], "1.2.3", 1)
    zero = list(lines)
    zero[motion + 1] = "Frames: 0"
    tiny = re.sub(r"OFFSET ([-\d. ]+)", lambda m: "OFFSET " + " ".join(
        f"{float(v) * 1e-4:.6f}" for v in m.group(1).split()), good)
    return {
        "empty": ("", "empty file"),
        "magic": ("HIERARCH\n" + good[9:], "not a BVH file"),
        "truncated_hierarchy": (good[:good.index("JOINT RightArm") + 30], "truncated"),
        "truncated_motion": ("\n".join(cut_row) + "\n", "truncated"),
        "zero_frames": ("\n".join(zero[:motion + 3]) + "\n", "zero frames"),
        "channel_count": ("\n".join(fewer) + "\n", "inconsistent channel count"),
        "nan": ("\n".join(nan) + "\n", "NaN"),
        "non_numeric": ("\n".join(word) + "\n", "non-numeric value '1.2.3'"),
        "units": (tiny, "unknown units"),
    }


@pytest.mark.parametrize("case", ["empty", "magic", "truncated_hierarchy", "truncated_motion", "zero_frames",
                                  "channel_count", "nan", "non_numeric", "units"])
def test_bvh_bad_input(tmp_path, case):
    frames = [f"{i} 90 0 {i} 0 0 10 50 0 {i}" for i in range(4)]
    text, problem = _bad_bvh_cases(_small_bvh(frames=frames))[case]
    path = tmp_path / f"{case}.bvh"
    path.write_text(text)
    with pytest.raises(MocapError) as info:
        read_bvh(path)
    msg = str(info.value)
    assert msg.startswith(str(path)) and problem in msg and "\n" not in msg, msg


def _bad_c3d(tmp_path: Path, good: Path, case: str) -> tuple[Path, str]:
    data = bytearray(good.read_bytes())
    path = tmp_path / f"{case}.c3d"
    if case == "empty":
        data, problem = b"", "empty file"
    elif case == "magic":
        data[1], problem = 0x51, "not a C3D file"
    elif case == "truncated":
        data, problem = data[:len(data) // 2], "truncated"
    elif case == "zero_frames":
        data[8:10], problem = struct.pack("<H", 0), "zero frames"
    elif case == "all_nan":
        write_c3d(str(path), ["A", "B"], np.full((10, 2, 3), np.nan), fps=120)
        return path, "occluded"
    elif case == "units":
        c = ezc3d.c3d(str(good))
        c["parameters"]["POINT"]["UNITS"]["value"] = ["furlong"]
        c.write(str(path))
        return path, "unknown units 'furlong'"
    path.write_bytes(bytes(data))
    return path, problem


@pytest.mark.parametrize("case", ["empty", "magic", "truncated", "zero_frames", "all_nan", "units"])
def test_c3d_bad_input(tmp_path, c3d_pair, case):
    path, problem = _bad_c3d(tmp_path, c3d_pair[1] / "mocap_00.c3d", case)
    with pytest.raises(MocapError) as info:
        read_c3d(path)
    msg = str(info.value)
    assert msg.startswith(str(path)) and problem in msg and "\n" not in msg, msg


def test_batch_cli_goes_on_and_reports(tmp_path, c3d_pair, capsys):
    src = tmp_path / "in"
    src.mkdir()
    (src / "good.c3d").write_bytes((c3d_pair[1] / "mocap_00.c3d").read_bytes())
    (src / "good.bvh").write_text(_small_bvh())
    (src / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    (src / "empty.c3d").write_bytes(b"")
    (src / "notes.txt").write_text("ignored")
    out = tmp_path / "out"
    rc = ingest_main([str(src), "--out", str(out), "-q"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "2 file(s) failed" in err and "bad.bvh: truncated" in err and "empty.c3d: empty file" in err
    assert sorted(p.name for p in out.iterdir()) == ["good.bvh.json", "good.bvh.npz",
                                                     "good.c3d.json", "good.c3d.npz"]   # no temp files
    clip = mocap_clip.load(out / "good.c3d.json")
    assert clip.meta["clip"] == "good" and clip.arrays["marker_positions"].shape[1] == len(MARKER_LABELS)
    assert ingest_main([str(src / "good.bvh"), "--out", str(out), "-q"]) == 0
