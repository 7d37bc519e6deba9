"""A skill's whole-body style for the interception player, from its reference motions.

The planner and the paddle IK decide where the blade meets the ball; they say
nothing of how the rest of the body moves, so without this every skill swings
alike and the held-out judges cannot tell them apart. Here each skill's
reference motions (the retargeted strokes of the motion library) give:

- the contact frame of every motion: the segment's recorded hit time when the
  motion's segments artifact (its second input) is on disk with the recorded
  hash and has a contact for the segment; otherwise the paddle's world speed
  peak, which is how the segmenter finds contacts in the first place
  (pipeline.mocap.segment);
- its swing: from the last frame before the contact where the paddle moves
  slower than ``SWING_SPEED_FRACTION`` of the peak to the first such frame
  after it (the motion's ends when it never slows so much);
- the posture (31 joint angles) as a function of tau, the time relative to the
  contact: on [-windup, +follow] the motion's wind-up is time-warped onto the
  controller's ``StrokeTiming.windup`` and its follow-through onto ``follow``,
  so the swing lasts as long as the controller's; before and after the swing
  the motion plays at its own speed (its approach and backswing, its
  recovery), so the whole stroke the judges see is the skill's;
- the ready posture: the mean of the frames before the swing.

A skill's style is the one motion nearest the skill's mean posture curve
(``pick="medoid"``: a posture a person took, not a blend of several) or the
mean curve itself (``pick="mean"``). Joint angles are pelvis-relative except
the root's, which the style leaves out: the player's pelvis is its balance's.

``python -m training.skills.interception.style --motions motion_library.json``
prints each skill's style (its motion, contact source, swing length).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from data_schemas import base, motion_library, reference_motion, segments
from data_schemas.skills import SKILLS
from world import humanoid

SWING_SPEED_FRACTION = 0.2   # of the peak paddle speed: slower is before the swing or after it
SAMPLE_DT = 1.0 / 120.0      # s between the tau samples of a style's posture curve
# how much of the style each joint takes (1: all of it). The legs take none by default: with
# half of the references' crouch, forehand drives returned 10 of 32 balls, without it 15
# (17 unstyled; docs/results/2026-12-24-players.md, "Styled strokes")
LEG_WEIGHT = 0.0
READY_BLEND = 0.1            # s before the wind-up over which the ready posture turns into the swing's first


@dataclasses.dataclass(frozen=True)
class MotionTiming:
    """Where one reference motion's stroke is, in frames (fractional) of the motion."""
    contact: float
    swing_start: float
    swing_end: float
    contact_source: str      # "segment" or "speed_peak"


@dataclasses.dataclass(frozen=True)
class SkillStyle:
    """One skill's posture curve around the contact and its ready posture."""
    skill: str
    tau: np.ndarray          # (T,) s from the contact: the approach, -windup .. +follow, the recovery
    posture: np.ndarray      # (SAMPLES, 31) joint angles, JOINT_NAMES order
    ready: np.ndarray        # (31,)
    motions: tuple           # the names of the motions it comes from
    contact_sources: tuple   # per motion, "segment" or "speed_peak"
    swing_frames: tuple      # per motion, (wind-up, follow-through) in the motion's own frames

    def at(self, tau: float) -> np.ndarray:
        """(31,) the posture at ``tau`` s from the contact: the curve where it is defined,
        the ready posture until READY_BLEND s before the curve's start and a straight
        blend between the two in that time, the curve's last posture after it."""
        first = self.tau[0]
        if tau < first:
            w = float(np.clip((tau - (first - READY_BLEND)) / READY_BLEND, 0.0, 1.0))
            return self.ready + w * (self.posture[0] - self.ready)
        tau = min(tau, self.tau[-1])
        k = int(np.clip(np.searchsorted(self.tau, tau) - 1, 0, len(self.tau) - 2))
        w = (tau - self.tau[k]) / (self.tau[k + 1] - self.tau[k])
        return self.posture[k] + w * (self.posture[k + 1] - self.posture[k])


@dataclasses.dataclass(frozen=True)
class Style:
    """Every skill's style, built from one motion library."""
    skills: dict             # skill name -> SkillStyle
    windup: float
    follow: float
    weights: np.ndarray      # (31,) the share of the style each joint takes
    library: str             # the manifest it came from
    library_sha256: str
    pick: str

    def posture(self, skill: str, tau: float) -> np.ndarray | None:
        """The skill's posture at ``tau`` (None when the library has no motion of it)."""
        style = self.skills.get(skill)
        return None if style is None else style.at(tau)

    def blend(self, ready: np.ndarray, posture: np.ndarray, weight: float = 1.0) -> np.ndarray:
        """The posture to play: ``ready`` moved ``weight`` of the way (per joint, times
        ``weights``) towards the style's ``posture``."""
        return ready + weight * self.weights * (posture - ready)

    def describe(self) -> str:
        return (f"styled from {self.library} ({self.pick} of each skill's motions: "
                f"{', '.join(self.skills) or 'none'})")


def paddle_speed(paddle_pos: np.ndarray, fps: float) -> np.ndarray:
    """(F,) the paddle site's world speed, m/s, by central differences."""
    if len(paddle_pos) < 2:
        return np.zeros(len(paddle_pos))
    return np.linalg.norm(np.gradient(np.asarray(paddle_pos, float), 1.0 / fps, axis=0), axis=1)


def speed_peak(speed: np.ndarray) -> float:
    """The fastest frame, refined by a parabola through it and its neighbours."""
    k = int(np.argmax(speed))
    if 0 < k < len(speed) - 1:
        den = speed[k - 1] - 2 * speed[k] + speed[k + 1]
        if den < 0:
            return k + float(np.clip(0.5 * (speed[k - 1] - speed[k + 1]) / den, -0.5, 0.5))
    return float(k)


def segment_contact(artifact: base.Artifact) -> float | None:
    """The motion's contact frame from its segments artifact (the hit time the
    segmenter or a label recorded), or None when the artifact is absent, changed
    since the motion was made, or has no contact for the motion's segment."""
    for record in artifact.inputs:
        path = Path(record.get("path", ""))
        if not path.is_file() or base.sha256_file(path) != record.get("sha256"):
            continue
        try:
            seg_art = segments.load(path)
        except (ValueError, OSError):
            continue
        for seg in seg_art.meta.get("segments", []):
            if seg.get("index") == artifact.meta["segment_index"] and seg.get("contact") is not None:
                return (seg["contact"] - seg["start"]) * artifact.meta["fps"]
    return None


def motion_timing(paddle_pos: np.ndarray, fps: float, contact: float | None = None) -> MotionTiming:
    """The stroke of one motion: its contact (``contact`` in frames when known, else the
    speed peak) and its swing's ends (the paddle slower than SWING_SPEED_FRACTION of the peak)."""
    speed = paddle_speed(paddle_pos, fps)
    last = len(speed) - 1
    source = "segment"
    if contact is None or not 0 <= contact <= last:
        contact, source = speed_peak(speed), "speed_peak"
    slow = speed < SWING_SPEED_FRACTION * speed.max() if speed.max() > 0 else np.ones(len(speed), bool)
    k = int(np.floor(contact))
    before = np.flatnonzero(slow[:k + 1])
    after = np.flatnonzero(slow[k + 1:])
    start = float(before[-1]) if before.size else 0.0
    end = float(k + 1 + after[0]) if after.size else float(last)
    return MotionTiming(float(contact), min(start, contact), max(end, contact), source)


def motion_frames(timing: MotionTiming, tau: np.ndarray, windup: float, follow: float, fps: float) -> np.ndarray:
    """The motion's (fractional) frames at tau: its wind-up warped onto [-windup, 0],
    its follow-through onto [0, follow], before and after them its own speed."""
    tau = np.asarray(tau, float)
    pre = timing.swing_start + (tau + windup) * fps
    warp_in = timing.contact + tau / windup * (timing.contact - timing.swing_start)
    warp_out = timing.contact + tau / follow * (timing.swing_end - timing.contact)
    post = timing.swing_end + (tau - follow) * fps
    return np.select([tau < -windup, tau < 0, tau <= follow], [pre, warp_in, warp_out], post)


def posture_curve(dof_pos: np.ndarray, timing: MotionTiming, tau: np.ndarray, windup: float,
                  follow: float, fps: float) -> np.ndarray:
    """(len(tau), 31) the motion's joint angles at tau (motion_frames; linear between
    frames, the first and last frame held beyond the motion's ends)."""
    frames = motion_frames(timing, tau, windup, follow, fps)
    index = np.arange(len(dof_pos))
    return np.stack([np.interp(frames, index, dof_pos[:, j]) for j in range(dof_pos.shape[1])], 1)


def build_skill(skill: str, motions: list, windup: float, follow: float, fps: float,
                pick: str = "medoid") -> SkillStyle:
    """A SkillStyle from (name, dof_pos (F, 31), MotionTiming) of one skill's motions at
    ``fps``. The curve spans the median motion's approach and recovery."""
    if not motions:
        raise ValueError(f"{skill}: no reference motions")
    approach = float(np.median([t.swing_start for _, _, t in motions])) / fps
    recovery = float(np.median([len(q) - 1 - t.swing_end for _, q, t in motions])) / fps
    first, last = -windup - approach, follow + recovery
    tau = np.linspace(first, last, int(round((last - first) / SAMPLE_DT)) + 1)
    curves = np.stack([posture_curve(q, t, tau, windup, follow, fps) for _, q, t in motions])
    readies = np.stack([q[:int(t.swing_start) + 1].mean(0) for _, q, t in motions])
    mean = curves.mean(0)
    if pick == "mean":
        chosen = list(range(len(motions)))
        posture, ready = mean, readies.mean(0)
    elif pick == "medoid":
        best = int(np.argmin(((curves - mean) ** 2).sum((1, 2))))
        chosen = [best]
        posture, ready = curves[best], readies[best]
    else:
        raise ValueError(f"pick: 'medoid' or 'mean', got {pick!r}")
    lo, hi = humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1]
    swing_frames = [(motions[i][2].contact - motions[i][2].swing_start, motions[i][2].swing_end - motions[i][2].contact)
                   for i in chosen]
    return SkillStyle(skill, tau, np.clip(posture, lo, hi), np.clip(ready, lo, hi),
                      tuple(motions[i][0] for i in chosen), tuple(motions[i][2].contact_source for i in chosen),
                      tuple(swing_frames))


def default_weights(leg_weight: float = LEG_WEIGHT) -> np.ndarray:
    """(31,) every joint takes all of the style, the legs ``leg_weight`` of it."""
    legs = [j for j, name in enumerate(humanoid.JOINT_NAMES) if any(k in name for k in ("hip", "knee", "ankle"))]
    weights = np.ones(humanoid.NUM_JOINTS)
    weights[legs] = leg_weight
    return weights


def from_library(manifest, windup: float, follow: float, pick: str = "medoid", skills=None,
                 leg_weight: float = LEG_WEIGHT) -> Style:
    """Every skill's style from a motion library manifest (each motion checked against
    its hash). ``windup``/``follow``: the controller's StrokeTiming. Raises
    FileNotFoundError or ValueError (base.SchemaError) naming the file on bad input."""
    if windup <= 0 or follow <= 0:
        raise ValueError(f"windup and follow must be positive, got {windup}, {follow}")
    manifest = Path(manifest)
    if not manifest.is_file():
        raise FileNotFoundError(f"{manifest}: no motion library here")
    lib = motion_library.load(manifest)
    if list(lib.meta["joint_names"]) != list(humanoid.JOINT_NAMES):
        raise base.SchemaError(manifest, "meta.joint_names", "are not the humanoid's joints in its order")
    fps = float(lib.meta["fps"])
    want = set(SKILLS if skills is None else skills)
    per_skill: dict = {}
    for entry, path in zip(lib.meta["motions"], motion_library.resolve(lib)):
        if entry["skill"] not in want:
            continue
        art = reference_motion.load(path)
        if list(art.meta["joint_names"]) != list(humanoid.JOINT_NAMES):
            raise base.SchemaError(path, "meta.joint_names", "are not the humanoid's joints in its order")
        if abs(float(art.meta["fps"]) - fps) > 1e-6:
            raise base.SchemaError(path, "meta.fps", f"is {art.meta['fps']}, the library's is {fps}")
        if art.meta["n_frames"] < 3:
            continue     # too short to have a swing
        timing = motion_timing(art.arrays["paddle_pos"], art.meta["fps"], segment_contact(art))
        per_skill.setdefault(entry["skill"], []).append((entry["name"], art.arrays["dof_pos"], timing))
    styles = {skill: build_skill(skill, per_skill[skill], windup, follow, fps, pick)
              for skill in SKILLS if skill in per_skill}
    return Style(styles, windup, follow, default_weights(leg_weight), str(manifest.resolve()),
                 base.sha256_file(manifest), pick)


def library_of(skills_dir) -> Path | None:
    """The motion library a train-skills folder was trained on (its resolved_config.yaml's
    ``motions``), or None when the folder does not name one."""
    import yaml

    config = Path(skills_dir) / "resolved_config.yaml"
    if not config.is_file():
        return None
    try:
        motions = (yaml.safe_load(config.read_text()) or {}).get("motions")
    except (yaml.YAMLError, AttributeError):
        return None
    return Path(motions) if motions else None


def for_player(skills_dir=None, motions=None, windup: float = 0.25, follow: float = 0.15):
    """(Style or None, one line saying what the player plays). ``motions``: a library given
    by the user (bad input raises); else the library of the train-skills folder
    ``skills_dir``, when it names one that loads (otherwise unstyled, and the line says why)."""
    if motions is not None:
        style = from_library(motions, windup, follow)
        return style, style.describe()
    library = library_of(skills_dir) if skills_dir is not None else None
    if library is None:
        return None, "unstyled (no motion library named by the skills folder)"
    try:
        style = from_library(library, windup, follow)
    except (FileNotFoundError, ValueError) as e:
        return None, f"unstyled ({e})"
    return style, style.describe()


def main(argv=None) -> int:
    from core.cli import InputError

    ap = argparse.ArgumentParser(prog="python -m training.skills.interception.style",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--motions", type=Path, required=True, help="motion_library.json")
    ap.add_argument("--pick", choices=("medoid", "mean"), default="medoid")
    a = ap.parse_args(argv)
    from training.skills.interception.controller import StrokeTiming
    timing = StrokeTiming()
    try:
        style = from_library(a.motions, timing.windup, timing.follow, a.pick)
    except (FileNotFoundError, ValueError) as e:
        raise InputError(str(e)) from None
    print(style.describe())
    for skill, s in style.skills.items():
        moved = np.abs(s.posture - s.ready).max(0)
        top = ", ".join(humanoid.JOINT_NAMES[j] for j in np.argsort(-moved)[:3])
        print(f"{skill}: {', '.join(s.motions)}; contact from {', '.join(s.contact_sources)}; swing "
              + ", ".join(f"{w:.1f}+{f:.1f} frames" for w, f in s.swing_frames) + f"; most moved: {top}")
    return 0


if __name__ == "__main__":
    from core.cli import run_main
    sys.exit(run_main(main))
