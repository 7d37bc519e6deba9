"""The interception player's skill styles (training.skills.interception.style) and the
controller playing them."""
from __future__ import annotations

import json
import types

import numpy as np
import pytest
import torch

from core.cli import run_main
from data_schemas import base, segments
from training.skills import eval as skills_eval
from training.skills.interception import controller as interception, style
from training.skills.motions import synthetic_library
from world import humanoid

WINDUP, FOLLOW = interception.StrokeTiming().windup, interception.StrokeTiming().follow


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return synthetic_library(tmp_path_factory.mktemp("style_lib"), motions_per_skill=3, n_frames=40, seed=3)


def _bump_path(n=41, fps=30.0, peak=20.3, width=3.0):
    """A paddle moving along x with a Gaussian speed profile peaking at frame ``peak``."""
    t = np.arange(n)
    speed = np.exp(-0.5 * ((t - peak) / width) ** 2)
    x = np.cumsum(speed) / fps
    return np.stack([x, np.zeros(n), np.zeros(n)], 1)


def test_timing_from_the_speed_peak_and_the_swing_ends():
    timing = style.motion_timing(_bump_path(), 30.0)
    assert timing.contact_source == "speed_peak"
    assert timing.contact == pytest.approx(20.3, abs=0.6)   # central differences of a sampled bump
    # 20 % of the peak: |t - peak| = width * sqrt(2 ln 5) = 5.37 frames either side
    assert 14 <= timing.swing_start <= 15.5 and 25 <= timing.swing_end <= 26.5


def test_a_recorded_contact_wins_unless_out_of_range():
    assert style.motion_timing(_bump_path(), 30.0, contact=18.0).contact == 18.0
    assert style.motion_timing(_bump_path(), 30.0, contact=18.0).contact_source == "segment"
    assert style.motion_timing(_bump_path(), 30.0, contact=99.0).contact_source == "speed_peak"


def test_segment_contact_read_from_the_motion_s_segments(tmp_path):
    seg_path = segments.save(tmp_path / "clip.json", {
        "clip": "clip", "source": "clip.bvh", "fps": 120.0, "n_frames": 600, "segments": [
            {"index": 0, "skill": "forehand_drive", "skill_index": 0, "start": 1.0, "end": 2.0, "contact": 1.5,
             "start_frame": 120, "end_frame": 240, "label_source": "auto", "confidence": 0.9}]})
    motion = types.SimpleNamespace(inputs=[base.input_record(seg_path)], meta={"segment_index": 0, "fps": 30.0})
    assert style.segment_contact(motion) == pytest.approx(15.0)      # 0.5 s after the start at 30 Hz
    # a segments file changed since the motion was made is not trusted
    stale = types.SimpleNamespace(inputs=[{"path": str(seg_path), "sha256": "0" * 64}], meta=motion.meta)
    assert style.segment_contact(stale) is None
    other = types.SimpleNamespace(inputs=motion.inputs, meta={"segment_index": 1, "fps": 30.0})
    assert style.segment_contact(other) is None


def test_posture_curve_warps_the_swing_and_plays_the_rest_at_its_own_speed():
    fps = 30.0
    timing = style.MotionTiming(contact=20.0, swing_start=16.0, swing_end=23.0, contact_source="segment")
    ramp = np.tile(np.arange(40.0)[:, None], (1, humanoid.NUM_JOINTS))   # joint angle = frame index
    tau = np.array([-WINDUP - 0.2, -WINDUP, -WINDUP / 2, 0.0, FOLLOW, FOLLOW + 0.1, 5.0])
    frames = style.posture_curve(ramp, timing, tau, WINDUP, FOLLOW, fps)[:, 0]
    np.testing.assert_allclose(frames, [16 - 0.2 * fps, 16, 18, 20, 23, 23 + 0.1 * fps, 39], atol=1e-9)


def test_library_styles(library):
    built = style.from_library(library, WINDUP, FOLLOW)
    assert set(built.skills) == {"forehand_drive", "backhand_push"}
    names = json.loads(library.read_text())["meta"]["motions"]
    for skill, skill_style in built.skills.items():
        assert len(skill_style.motions) == 1 and skill_style.motions[0].startswith(f"synth_{skill}")
        assert skill_style.contact_sources == ("speed_peak",)   # synthetic motions have no segments
        assert skill_style.tau[0] <= -WINDUP and skill_style.tau[-1] >= FOLLOW
        # continuous: a step of 1 ms moves no joint by more than the curve's largest slope allows
        slope = np.abs(np.diff(skill_style.posture, axis=0)).max() / style.SAMPLE_DT
        for tau in (-WINDUP, 0.0, FOLLOW):
            assert np.abs(skill_style.at(tau + 1e-3) - skill_style.at(tau)).max() <= slope * 1e-3 + 1e-9
        # long before the curve it is the ready posture, long after the curve's last
        np.testing.assert_allclose(skill_style.at(-10.0), skill_style.ready)
        np.testing.assert_allclose(skill_style.at(10.0), skill_style.posture[-1])
    assert len(names) == 6
    # the skills' swings move different joints (the synthetic library's design)
    drive, push = built.skills["forehand_drive"], built.skills["backhand_push"]
    j = humanoid.JOINT_NAMES.index
    assert np.ptp(drive.posture[:, j("right_shoulder_y")]) > 0.3 > np.ptp(push.posture[:, j("right_shoulder_y")])
    assert np.ptp(push.posture[:, j("left_elbow")]) > 0.3 > np.ptp(drive.posture[:, j("left_elbow")])
    mean = style.from_library(library, WINDUP, FOLLOW, pick="mean")
    assert len(mean.skills["forehand_drive"].motions) == 3
    # the legs take LEG_WEIGHT of the style, the rest all of it
    blended = built.blend(np.zeros(humanoid.NUM_JOINTS), np.ones(humanoid.NUM_JOINTS))
    assert blended[j("right_knee")] == style.LEG_WEIGHT and blended[j("left_elbow")] == 1.0


def test_bad_libraries(library, tmp_path):
    with pytest.raises(FileNotFoundError, match="no motion library"):
        style.from_library(tmp_path / "missing.json", WINDUP, FOLLOW)
    with pytest.raises(ValueError, match="pick"):
        style.from_library(library, WINDUP, FOLLOW, pick="best")
    with pytest.raises(ValueError, match="positive"):
        style.from_library(library, 0.0, FOLLOW)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        style.from_library(bad, WINDUP, FOLLOW)


def test_cli_one_line_on_bad_input(tmp_path, capsys, library):
    assert run_main(style.main, ["--motions", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.json" in err[0]
    assert run_main(style.main, ["--motions", str(library)]) == 0
    assert "forehand_drive: synth_forehand_drive" in capsys.readouterr().out


def test_player_finds_the_skills_folder_s_library(tmp_path, library):
    assert style.for_player(tmp_path)[0] is None            # no resolved_config.yaml
    (tmp_path / "resolved_config.yaml").write_text(f"seed: 0\nmotions: {library}\n")
    played, note = style.for_player(tmp_path)
    assert played is not None and note.startswith("styled from") and str(library.resolve()) in note
    (tmp_path / "resolved_config.yaml").write_text(f"motions: {tmp_path / 'gone.json'}\n")
    played, note = style.for_player(tmp_path)
    assert played is None and "unstyled" in note and "gone.json" in note
    with pytest.raises(FileNotFoundError):                 # a library the user names must load
        style.for_player(tmp_path, motions=tmp_path / "gone.json")
    ctrl = skills_eval.default_loader(0, motions=library)(tmp_path, "interception")
    assert ctrl.style is not None and ctrl.style_note.startswith("styled")


def test_controller_plays_the_style_off_the_chain(library):
    built = style.from_library(library, WINDUP, FOLLOW)
    with pytest.raises(ValueError, match="timing"):
        interception.InterceptionController(timing=interception.StrokeTiming(windup=0.3), style=built)
    hc = skills_eval.HarnessConfig(episodes=1, num_envs=1)
    env = skills_eval.make_env(hc, 0)
    launches = skills_eval.random_launches(hc, 0)
    skill = torch.tensor([4])      # backhand_push: its synthetic swing moves the left elbow and right knee
    target = torch.tensor([[0.8, 0.0]])
    # the tracker corrects the chain and the balance joints; the left arm and neck are the style's alone
    free = np.array([j for j in interception.OFF_CHAIN
                     if not any(k in humanoid.JOINT_NAMES[j] for k in ("hip", "ankle"))])
    outputs = {}
    for name, chosen in (("plain", None), ("styled", built)):
        # upright: leaning in moves the knees too, as the footwork's turn does (not the style's)
        ctrl = interception.InterceptionController(
            style=chosen, timing=interception.StrokeTiming(reach_in_from=float("inf"))).bind(env)
        env.reset(None, ball_state=launches.states(np.zeros(1, int), np.zeros(1, int)))
        ctrl.reset([0])
        obs = env.observe()[0]
        rows = []
        for _ in range(12):
            act = ctrl.act(obs, skill, target).numpy()[0]
            rows.append((act, ctrl.have_plan[0], ctrl.clock[0] + ctrl.timing.lead - ctrl.plan_time[0],
                         ctrl.style_clock[0]))
            obs = env.step(act[None]).obs[0]
        outputs[name] = rows
    planned = [k for k, row in enumerate(outputs["styled"]) if row[1]]
    assert planned, "the controller never planned the ball"
    ready = interception.InterceptionController().ready
    push = built.skills["backhand_push"]
    for k in planned[1:]:
        act, _, tau, since = outputs["styled"][k]
        weight = min(1.0, since / interception.STYLE_BLEND_IN)
        expected = ready + weight * built.weights * (push.at(tau) - ready)
        np.testing.assert_allclose(act[free], expected[free], atol=1e-5)
        np.testing.assert_allclose(outputs["plain"][k][0][free], ready[free], atol=1e-6)
    # once blended in, the styled body is not the ready pose
    last = outputs["styled"][planned[-1]]
    assert last[3] >= interception.STYLE_BLEND_IN
    assert np.abs(last[0][free] - ready[free]).max() > 0.05


def _style_sheet():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "bench" / "style_sheet.py"
    spec = importlib.util.spec_from_file_location("style_sheet", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_style_sheet_bad_input(tmp_path, capsys, library):
    sheet = _style_sheet()
    cases = [(["--motions", str(tmp_path / "none.json"), "--out", str(tmp_path / "s.png")], "none.json"),
             (["--motions", str(library), "--out", str(tmp_path / "s.jpg")], "s.jpg"),
             (["--motions", str(library), "--out", str(tmp_path / "s.png"), "--times", "a,b"], "--times")]
    for argv, named in cases:
        assert run_main(sheet.main, argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and named in err[0]
    assert not list(tmp_path.iterdir())      # nothing written
