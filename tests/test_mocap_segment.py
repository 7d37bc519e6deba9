"""Stroke segmentation on the synthetic fixtures: detection, boundaries, skills, labels, CLI."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from data_schemas import segments as segments_schema
from data_schemas.skills import SKILLS
from pipeline.fixtures.mocap import generate_mocap_fixtures
from pipeline.mocap.ingest import read_capture
from pipeline.mocap.segment import classify, load_labels, main as segment_main, segment_clip

BOUNDARY_TOL_S = 0.1


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("seg_clean")
    generate_mocap_fixtures(out, seed=21, n_clips=2, strokes_per_clip=10)
    return out


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """3 mm marker noise (several times a Vicon system's) and occlusion gaps, short and long."""
    out = tmp_path_factory.mktemp("seg_noisy")
    generate_mocap_fixtures(out, seed=22, n_clips=2, strokes_per_clip=10, noise_mm=3.0, gaps=True,
                            formats=("c3d",), n_short_gaps=12, n_long_gaps=4)
    return out


def _score(folder: Path, fmt: str, n_clips=2):
    """(correct, total, boundary errors (start, end, contact), detected count, truth count)."""
    correct = total = detected = 0
    errors = []
    for i in range(n_clips):
        name = f"mocap_{i:02d}"
        truth = json.loads((folder / f"{name}.truth.json").read_text())
        clip = read_capture(folder / f"{name}.{fmt}")
        strokes = segment_clip(clip.meta, clip.arrays, use_events=False)   # the automatic result only
        detected += len(strokes)
        for t in truth["strokes"]:
            total += 1
            match = [s for s in strokes if s.start <= t["contact"] <= s.end]
            if len(match) != 1:
                continue
            s = match[0]
            assert s.label_source == "auto" and 0 < s.confidence <= 1
            correct += s.skill == t["skill"]
            errors.append((s.start - t["start"], s.end - t["end"], s.contact - t["contact"]))
    return correct, total, np.abs(np.array(errors)), detected


@pytest.mark.parametrize("fmt", ["bvh", "c3d"])
def test_clean_fixtures_exact(clean, fmt):
    correct, total, err, detected = _score(clean, fmt)
    assert detected == total == 20
    assert correct == total, f"label accuracy {correct}/{total}"
    assert err[:, :2].max() < BOUNDARY_TOL_S, err.max(axis=0)
    assert err[:, 2].max() < 1.5 / 120   # contact = speed peak, within 1.5 frames


def test_noisy_fixtures_with_gaps(noisy):
    correct, total, err, detected = _score(noisy, "c3d")
    assert detected == total == 20
    assert correct >= 0.95 * total, f"label accuracy {correct}/{total}"
    assert len(err) == total and err[:, :2].max() < BOUNDARY_TOL_S, err.max(axis=0)


def test_classify_rule():
    base = {"speed": 7.0, "lateral": -0.3, "swing_lateral": 0.7, "vertical": 0.5, "above_shoulder": -0.2}
    cases = {
        "forehand_drive": {},
        "forehand_push": {"speed": 2.5, "vertical": -0.2, "swing_lateral": 0.4, "lateral": -0.15},
        "forehand_smash": {"speed": 13.0, "vertical": -0.45, "above_shoulder": 0.25},
        "backhand_drive": {"lateral": 0.05, "swing_lateral": -0.7},
        "backhand_push": {"speed": 2.5, "vertical": -0.2, "lateral": 0.25, "swing_lateral": -0.3},
    }
    for skill, change in cases.items():
        got, conf, probs = classify({**base, **change})
        assert got == skill and conf > 0.6 and abs(sum(probs.values()) - 1) < 1e-9
    # the set has no backhand smash: that motion is a backhand drive
    assert classify({**base, **cases["forehand_smash"], **cases["backhand_drive"]})[0] == "backhand_drive"
    # conflicting cues give a low confidence
    assert classify({**base, "speed": 4.5, "vertical": 0.0})[1] < 0.6


def test_labels_win_over_events_and_auto(clean, tmp_path):
    truth = json.loads((clean / "mocap_00.truth.json").read_text())
    t0, t1 = truth["strokes"][0], truth["strokes"][1]
    wrong = next(s for s in SKILLS if s != t0["skill"])
    labels = tmp_path / "labels.csv"
    labels.write_text("clip,start,end,skill\n"
                      f"mocap_00,{t0['start'] - 0.05},{t0['end'] + 0.05},{wrong}\n"
                      f"mocap_00.c3d,0.05,0.4,Backhand Push\n")   # a span with no detected stroke
    lab = load_labels(labels)["mocap_00"]
    for fmt in ("c3d", "bvh"):
        clip = read_capture(clean / f"mocap_00.{fmt}")
        strokes = segment_clip(clip.meta, clip.arrays, lab)
        assert len(strokes) == 11
        first, second = strokes[0], strokes[1]
        assert (first.skill, first.label_source, first.confidence) == ("backhand_push", "manual", 1.0)
        assert (second.skill, second.label_source) == (wrong, "manual")
        assert second.start == pytest.approx(t0["start"] - 0.05) and second.end == pytest.approx(t0["end"] + 0.05)
        assert second.auto_skill == t0["skill"]        # the review file still shows what the rule said
        rest = strokes[2:]
        want = "c3d_event" if fmt == "c3d" else "auto"
        assert all(s.label_source == want for s in rest)
        assert [s.skill for s in rest] == [t["skill"] for t in truth["strokes"][1:]]
        if fmt == "c3d":   # event boundaries are the truth the fixture wrote
            assert rest[0].start == pytest.approx(t1["start"], abs=1e-5)


def test_contact_only_events_relabel(clean):
    clip = read_capture(clean / "mocap_01.c3d")
    truth = json.loads((clean / "mocap_01.truth.json").read_text())
    t = truth["strokes"][3]
    other = next(s for s in SKILLS if s != t["skill"])
    clip.meta["events"] = [{"label": other, "context": "Right", "description": "contact", "time": t["contact"]},
                           {"label": "Foot Strike", "context": "Left", "description": "", "time": 1.0}]
    strokes = segment_clip(clip.meta, clip.arrays)
    hit = [s for s in strokes if s.start <= t["contact"] <= s.end]
    assert len(hit) == 1 and hit[0].skill == other and hit[0].label_source == "c3d_event"
    assert sum(s.label_source == "auto" for s in strokes) == len(strokes) - 1


def test_cli_outputs(clean, tmp_path, capsys):
    src = tmp_path / "in"
    src.mkdir()
    for f in ("mocap_00.bvh", "mocap_00.c3d", "mocap_00.truth.json"):
        (src / f).write_bytes((clean / f).read_bytes())
    (src / "broken.bvh").write_text("HIERARCHY\n")
    labels = tmp_path / "labels.json"
    labels.write_text(json.dumps([{"clip": "mocap_00", "start": 0.05, "end": 0.4, "skill": 4}]))
    out = tmp_path / "out"
    rc = segment_main(["--mocap", str(src), "--out", str(out), "--labels", str(labels), "-q"])
    captured = capsys.readouterr()
    assert rc == 1 and "broken.bvh" in captured.err          # the bad file is reported, the rest done
    assert "forehand_drive" in captured.out and "18 minutes" in captured.out
    for fmt in ("bvh", "c3d"):
        art = segments_schema.load(out / f"mocap_00.{fmt}.json")
        assert art.meta["clip"] == "mocap_00" and len(art.meta["segments"]) == 11
        assert art.meta["segments"][0]["label_source"] == "manual"
        assert (out / "plots" / f"mocap_00.{fmt}.png").read_bytes()[:4] == b"\x89PNG"
        assert (out / "clips" / f"mocap_00.{fmt}.json").is_file()
    with open(out / "review.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 22
    assert {"clip", "stroke", "start", "end", "contact", "skill", "label_source", "confidence"} <= set(rows[0])
    assert {r["label_source"] for r in rows} == {"manual", "auto", "c3d_event"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["strokes"] == 11 and summary["clips"] == {"mocap_00": "bvh"}   # one format per clip
    counts = {t["skill"]: t["count"] for t in summary["skills"]}
    assert sum(counts.values()) == 11 and counts["backhand_push"] >= 1
    with open(out / "summary.csv", newline="") as fh:
        assert [r["skill"] for r in csv.DictReader(fh)] == list(SKILLS)
    # a second run reads the ingested clips instead of the raw files
    rc = segment_main(["--mocap", str(out / "clips"), "--out", str(tmp_path / "again"), "--no-plots", "-q"])
    assert rc == 0 and len(segments_schema.load(tmp_path / "again" / "mocap_00.c3d.json").meta["segments"]) == 10


def test_bad_labels_file(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    bad = tmp_path / "labels.csv"
    bad.write_text("clip,start,end,skill\nx,1,2,tomahawk\n")
    assert segment_main(["--mocap", str(tmp_path / "in"), "--out", str(tmp_path / "o"), "--labels", str(bad)]) == 2
    assert "unknown skill 'tomahawk'" in capsys.readouterr().err
