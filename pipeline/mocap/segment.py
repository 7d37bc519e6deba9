"""Stroke segmentation: cut mocap clips into strokes and label each with one of the five skills.

    python -m pipeline.mocap.segment --mocap DIR --out DIR [--labels labels.csv|json]

``--mocap`` holds raw captures (.bvh/.c3d: ingested first into ``OUT/clips/``) and/or
mocap_clip artifacts. Per clip it writes ``OUT/<stem>.<format>.json`` (a segments
artifact), ``OUT/plots/<stem>.<format>.png`` (paddle speed, detected strokes, truth or
labels where known), and for the batch ``OUT/review.csv`` (every stroke with label
source and confidence) and ``OUT/summary.json`` / ``summary.csv`` (per skill count and
total duration).

Signals. The paddle point: for BVH the right-hand joint (its End Site when the hand is
a leaf: the finger tips, where a shakehand blade sits); for C3D the centroid of the
paddle markers (missing ones rebuilt from the others as a rigid body), else the right
wrist markers. Positions are smoothed and differentiated with a Savitzky-Golay filter
(cubic, 0.1 s window). ``v`` is the paddle's world speed (what hits the ball),
``u`` its speed relative to the pelvis (footwork moves the whole body, not the stroke).
``u`` is only used to find rests, so on noisy markers its window widens (up to 0.4 s)
until its noise, estimated from the positions' high-frequency residual, is below a
quarter of the rest level. The player is taken to be right-handed (as in the paper).

Detection rule (``detect_strokes``).
    A stroke is backswing -> forward swing -> recovery: the paddle stops only for an
    instant at the two turning points, but rests in the ready pose before and after.
    1. rest = u <= REST_SPEED (0.15 m/s; 4x the noise of u if that is higher) for at
       least MIN_REST_S (0.08 s); shorter dips (the turning points) do not count;
    2. every stretch between two rests is a candidate; it is a stroke when its peak
       world speed reaches MIN_STROKE_SPEED (1.5 m/s: pushes peak above 2 m/s, footwork
       stays below 1 m/s). A slow push can pause long enough at a turning point to
       look like rest there, so a stroke also runs on across every rest that is not
       in the ready pose: the paddle, in the body heading frame, more than READY_TOL
       (0.1 m) from where it was in the last hold (rest >= 0.3 s) before the stroke;
    3. contact = the world-speed peak inside it (sub-frame by a parabola through the
       peak and its neighbours): the ball is hit at the fastest point of the swing;
    4. start / end = where u leaves / returns to the rest level, moved outwards to the
       local speed minimum (at most 0.1 s) so the threshold does not shorten the stroke.

No-stroke rule (``stroke_likeness``). Walking, running, jumping and arm waving also
    move the hand fast, so every detected swing gets a stroke likeness, the product of
    three logistic cues: the paddle's peak speed relative to the pelvis over the pelvis's
    own peak speed (>= ARM_OVER_BODY, 2: in a stroke the arm moves much faster than the
    body; walking and jumping carry the hand with the body, ratio ~1); the pelvis's rise
    within the swing (< MAX_PELVIS_RISE, 0.2 m: jumps rise 0.3-0.5 m); and, where the
    capture has the left hand, its peak relative speed over the paddle's (< MAX_FREE_HAND,
    0.85: both arms swinging alike is a jump, a jog or a jumping jack). A swing whose
    likeness is below 0.5 is no stroke; the others keep it as a factor of their confidence.

Classification rule (``classify``), all at the contact frame.
    side: where and which way the paddle passes the body, in the body heading frame
        (left axis = right hip -> left hip, horizontal; forward = left x up) taken at
        the stroke start, in the ready stance: mid-swing the pelvis turns with the
        stroke and would carry the frame along. Two votes, summed as log-odds:
        - position: a right-hander's forehand passes on the right, lateral offset
          of the paddle from the pelvis < SIDE_SPLIT (-0.05 m); the backhand is
          played in front of the body or on its left;
        - direction: a forehand swings from the right towards the left (lateral
          velocity > 0), a backhand from the left outwards to the right (< 0).
    type, from three cues, each a logistic vote, multiplied:
        speed: push < 4.5 m/s < drive < 10.5 m/s < smash (ball-striking speeds are
            physical, so absolute m/s);
        direction: vertical share of the paddle velocity vz/|v|: drives brush upwards
            (> 0); pushes and smashes go down (< 0);
        height: contact above the shoulder -> smash (it is hit from overhead).
    The skill registry (data_schemas.skills) has no backhand smash: a style a side has
    no skill for votes for that side's drive, so a backhand that looks like a smash is
    a backhand drive. confidence = the winning skill's share of the combined votes.

Manual labels always win: a labels file (CSV or JSON rows of clip, start, end, skill,
optional contact) over C3D events (label = skill name, description start / contact /
end, as Vicon Nexus and the fixtures write them) over the automatic label. A label
replaces every detected stroke it overlaps (its start/end/skill are used, confidence
1); a label with no detected stroke becomes a segment of its own; a contact-only
event relabels the stroke it falls in.
"""
from __future__ import annotations

import argparse
import csv
import json
import logging
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.signal import savgol_coeffs, savgol_filter
from scipy.spatial.transform import Rotation

from core.cli import EXIT_USAGE, exit_code, run_main
from core.log import progress, setup_logging
from core.paths import stage_dir
from core.safe_paths import UnsafePathError, distinct_names, inside
from data_schemas import SchemaError, base, mocap_clip, segments as segments_schema
from data_schemas.skills import SKILL_INDEX, SKILL_REGISTRY, SKILLS, SkillRegistry

from .retarget.clusters import rebuild_landmarks
from .skeleton_maps import auto_joints, resolve_joints, resolve_markers

log = logging.getLogger("pipeline.mocap.segment")

SMOOTH_S = 0.1           # Savitzky-Golay window, s
REST_SPEED = 0.15        # m/s, body-relative paddle speed at rest
MIN_REST_S = 0.08        # s, shortest rest (longer than a turning-point stop)
MIN_STROKE_SPEED = 1.5   # m/s, peak world paddle speed of the slowest stroke
MAX_REST_WINDOW_S = 0.4  # s, widest smoothing of the rest-detection signal
LONG_REST_S = 0.3        # s, a rest this long is a hold in the ready pose
READY_TOL = 0.1          # m, paddle within this of the ready pose (body frame) = ready
MAX_STROKE_S = 2.5       # s, longest stroke the merging may build
MAX_REFINE_S = 0.1       # s, how far a boundary may move out to the speed minimum
SIDE_SPLIT = -0.05       # m, lateral paddle offset splitting forehand | backhand
PUSH_DRIVE_SPEED, DRIVE_SMASH_SPEED = 4.5, 10.5   # m/s
ARM_OVER_BODY = 2.0      # a stroke's peak paddle speed relative to the pelvis over the pelvis's peak speed
MIN_BODY_SPEED = 0.5     # m/s, the pelvis speed the ratio is floored at (a stroke from a still stance)
MAX_PELVIS_RISE = 0.2    # m, the pelvis rises and falls more than this in a jump, not in a stroke
MAX_FREE_HAND = 0.85     # free hand's peak relative speed over the paddle's: both arms alike = not a stroke
# per skill index (cycled past ten skills)
PLOT_COLOURS = ("tab:blue", "tab:green", "tab:red", "tab:orange", "tab:purple", "tab:brown", "tab:pink",
                "tab:olive", "tab:cyan", "tab:grey")
PAPER_MINUTES = 18.0     # the paper's capture: 18 minutes over the five skills
SOURCE_RANK = {"manual": 0, "c3d_event": 1, "auto": 2}


# ----------------------------------------------------------------------------- signals


@dataclass
class Signals:
    """Per-frame kinematics the detector and classifier read (m, s, z up)."""

    fps: float
    paddle: np.ndarray     # (N, 3) paddle point
    hips: np.ndarray       # (N, 3) pelvis centre
    left: np.ndarray       # (N, 3) horizontal unit vector to the body's left
    shoulder_z: np.ndarray  # (N,) right shoulder height
    free_hand: np.ndarray | None = None       # (N, 3) or markers (N, K, 3): the other (left) wrist
    hand: np.ndarray | None = None            # (N, 3) or (N, K, 3): the paddle hand's wrist
    velocity: np.ndarray = field(init=False)  # (N, 3) smoothed paddle velocity
    hip_speed: np.ndarray = field(init=False)  # (N,) pelvis world speed
    free_rel_speed: np.ndarray | None = field(init=False)  # (N,) free wrist speed relative to the pelvis
    hand_rel_speed: np.ndarray | None = field(init=False)  # (N,) paddle wrist speed relative to the pelvis
    speed: np.ndarray = field(init=False)     # (N,) world speed v
    rel_speed: np.ndarray = field(init=False)  # (N,) speed relative to the pelvis u (rest detection)
    rest_speed: float = field(init=False)     # m/s, the rest threshold used
    rest_window_s: float = field(init=False)  # s, smoothing window of rel_speed

    def __post_init__(self):
        self.paddle, self.hips = _fill_nan(self.paddle), _fill_nan(self.hips)
        self.left, self.shoulder_z = _fill_nan(self.left), _fill_nan(self.shoulder_z[:, None])[:, 0]
        window = _window(self.fps)
        self.velocity = _derivative(self.paddle, self.fps, window)
        self.speed = np.linalg.norm(self.velocity, axis=1)
        # Rest detection needs a quiet u: on noisy markers widen its window until the
        # speed noise is under a quarter of the rest level (at most MAX_REST_WINDOW_S).
        sigma = np.hypot(_position_noise(self.paddle), _position_noise(self.hips))
        while sigma * _gain(window, self.fps) > REST_SPEED / 4 and window / self.fps < MAX_REST_WINDOW_S:
            window += 2
        self.rest_window_s = window / self.fps
        self.rest_speed = max(REST_SPEED, 4.0 * sigma * _gain(window, self.fps))
        self.rel_speed = np.linalg.norm(_derivative(self.paddle - self.hips, self.fps, window), axis=1)
        self.hip_speed = np.linalg.norm(_derivative(self.hips, self.fps, window), axis=1)
        self.free_rel_speed = self.hand_rel_speed = None
        if self.free_hand is not None and not np.isnan(self.free_hand).all(axis=(0, -1)).all():
            # wrist against wrist: the paddle point sits further out on its arm than a wrist
            hand = self.paddle if self.hand is None or np.isnan(self.hand).all(axis=(0, -1)).all() else self.hand
            self.free_rel_speed = self._marker_speed(self.free_hand, window)
            self.hand_rel_speed = self._marker_speed(hand, window)

    def _marker_speed(self, points: np.ndarray, window: int) -> np.ndarray:
        """Speed relative to the pelvis of a point (N, 3), or the mean speed of a marker group
        (N, K, 3), each marker bridged over its own gaps: the group's mean position would jump
        where one marker drops out."""
        group = points if points.ndim == 3 else points[:, None]
        speeds = [np.linalg.norm(_derivative(_fill_nan(group[:, k]) - self.hips, self.fps, window), axis=1)
                  for k in range(group.shape[1]) if not np.isnan(group[:, k]).all()]
        return np.mean(speeds, axis=0)


def _position_noise(x: np.ndarray) -> float:
    """Per-axis std of the measurement noise, from the position's high-frequency residual.

    The residual of a cubic fit over 5 frames is nearly pure noise (a limb path is
    smooth over 40 ms at 120 Hz); the fit keeps part of the noise, hence the
    correction by the centre coefficient.
    """
    if len(x) < 7:
        return 0.0
    resid = x - savgol_filter(x, 5, 3, axis=0)
    keep = 1.0 - savgol_coeffs(5, 3)[2]
    sigma = 1.4826 * np.median(np.abs(resid - np.median(resid, axis=0)), axis=0) / np.sqrt(keep)
    return float(np.sqrt(np.mean(sigma ** 2)))


def _gain(window: int, fps: float) -> float:
    """Noise gain of the smoothed derivative: velocity std per unit position std."""
    return float(np.sqrt(np.sum(savgol_coeffs(window, 3, deriv=1, delta=1.0 / fps) ** 2)))


def _window(fps: float) -> int:
    return max(5, int(round(SMOOTH_S * fps)) | 1)


def _fill_nan(x: np.ndarray) -> np.ndarray:
    """Linear interpolation over NaN frames of (N, D) (detection signals only)."""
    x = np.array(x, dtype=np.float64)
    bad = np.isnan(x).any(axis=1)
    if bad.all():
        raise ValueError("signal is NaN in every frame")
    if bad.any():
        t = np.arange(len(x))
        for d in range(x.shape[1]):
            x[bad, d] = np.interp(t[bad], t[~bad], x[~bad, d])
    return x


def _derivative(x: np.ndarray, fps: float, window: int) -> np.ndarray:
    if len(x) < window:
        return np.gradient(x, 1.0 / fps, axis=0) if len(x) > 1 else np.zeros_like(x)
    return savgol_filter(x, window, 3, deriv=1, delta=1.0 / fps, axis=0)


def _horizontal_unit(v: np.ndarray) -> np.ndarray:
    v = np.array(v, dtype=np.float64)
    v[:, 2] = 0.0
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)


def rigid_fill(x: np.ndarray) -> np.ndarray:
    """Rebuild missing markers of a rigid cluster (N, K, 3) from >= 3 present ones (Kabsch)."""
    x = np.array(x, dtype=np.float64)
    present = ~np.isnan(x).any(axis=2)
    full = np.flatnonzero(present.all(axis=1))
    if len(full) == 0 or x.shape[1] < 3:
        return x
    template = x[full[len(full) // 2]]
    template = template - template.mean(axis=0)
    for i in np.flatnonzero(~present.all(axis=1) & (present.sum(axis=1) >= 3)):
        s = present[i]
        p, q = template[s], x[i, s]
        pc, qc = p.mean(axis=0), q.mean(axis=0)
        u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
        d = np.sign(np.linalg.det(vt.T @ u.T))
        r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
        x[i, ~s] = (template[~s] - pc) @ r.T + qc
    return x


def _bvh_joints(meta: dict, arrays: dict | None) -> tuple[dict, str]:
    """Canonical joints of a BVH clip: by names, gaps from the skeleton's rest offsets."""
    names, parents = list(meta["joint_names"]), list(meta.get("parents", []))
    offsets = meta.get("joint_offsets")
    if not parents or offsets is None or len(offsets) != len(parents):
        return resolve_joints(names), "names"
    rest = np.zeros((len(parents), 3))
    for j, p in enumerate(parents):
        rest[j] = offsets[j] if p < 0 else rest[p] + np.asarray(offsets[j], float)
    return auto_joints(names, parents, rest)


def signals_from_clip(meta: dict, arrays: dict) -> Signals:
    """The paddle, pelvis, heading and shoulder signals of a mocap_clip (BVH or C3D)."""
    fps = float(meta["fps"])
    if meta["source_format"] == "bvh":
        names = meta["joint_names"]
        found, _ = _bvh_joints(meta, arrays)
        missing = [k for k in ("hips", "r_hand") if k not in found]
        if missing:
            raise ValueError(f"no {' / '.join(missing)} joint among {', '.join(names[:8])} ...")
        pos, rot = arrays["joint_positions"].astype(np.float64), arrays["joint_rotations"]
        hand = found["r_hand"]
        paddle = pos[:, hand]
        tip = next((e["offset"] for e in meta.get("end_sites", []) if e["parent"] == names[hand]), None)
        if tip is not None:
            paddle = paddle + Rotation.from_quat(rot[:, hand].astype(np.float64), scalar_first=True).apply(tip)
        if "l_thigh" in found and "r_thigh" in found:
            left = pos[:, found["l_thigh"]] - pos[:, found["r_thigh"]]
        else:  # rest frame assumed to face +x (the BVH +Z of most exports)
            left = Rotation.from_quat(rot[:, found["hips"]].astype(np.float64), scalar_first=True).apply([0, 1, 0])
        shoulder = found.get("r_upper_arm", found.get("r_shoulder", found["hips"]))
        free = pos[:, found["l_hand"]] if "l_hand" in found else None
        return Signals(fps, paddle, pos[:, found["hips"]], _horizontal_unit(left), pos[:, shoulder, 2], free,
                       pos[:, hand])
    pts = arrays["marker_positions"].astype(np.float64)
    # CAST clusters: wrist landmarks seen only in a static stretch, placed by the forearm cluster
    rebuilt, _, _ = rebuild_landmarks({n: pts[:, i] for i, n in enumerate(meta["marker_names"])})
    for i, n in enumerate(meta["marker_names"]):   # only the samples the clip lacks
        key = n.split(":")[-1].upper()
        if key in rebuilt:
            pts[:, i] = np.where(np.isnan(pts[:, i]), rebuilt[key], pts[:, i])
    found = resolve_markers(meta["marker_names"])
    if "paddle" not in found and "r_hand" not in found:
        raise ValueError("no paddle markers (PAD*, BAT*, RACKET*) and no right wrist markers (RWRA + RWRB, or RWRI)")
    if "hips" not in found:
        raise ValueError("no pelvis markers (LASI, RASI, LPSI, RPSI)")
    with warnings.catch_warnings():   # frames where a whole marker group is NaN stay NaN (filled later)
        warnings.simplefilter("ignore", RuntimeWarning)
        if "paddle" in found:
            paddle = np.nanmean(rigid_fill(pts[:, found["paddle"]]), axis=1)
        else:
            paddle = np.nanmean(pts[:, found["r_hand"]], axis=1)
        pelvis = rigid_fill(pts[:, found["hips"]])          # order LASI, RASI, LPSI, RPSI
        hips = np.nanmean(pelvis, axis=1)
        left = (pelvis[:, 0] + pelvis[:, 2]) - (pelvis[:, 1] + pelvis[:, 3])
        shoulder = (np.nanmean(pts[:, found["r_upper_arm"]], axis=1)[:, 2] if "r_upper_arm" in found
                    else hips[:, 2] + 0.5)
        free = pts[:, found["l_hand"]] if "l_hand" in found else None
        wrist = pts[:, found["r_hand"]] if "r_hand" in found else None
    return Signals(fps, paddle, hips, _horizontal_unit(left), shoulder, free, wrist)


# ----------------------------------------------------------------------------- detection


@dataclass
class Stroke:
    start: float          # s
    end: float            # s
    contact: float | None
    skill: str = ""
    confidence: float = 0.0
    label_source: str = "auto"
    auto_skill: str = ""
    auto_confidence: float = 0.0
    features: dict = field(default_factory=dict)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) frame of every run of True."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1))


def _body_frame_paddle(sig: Signals) -> np.ndarray:
    """Paddle position relative to the pelvis in the heading frame (forward, left, up)."""
    rel = sig.paddle - sig.hips
    forward = np.cross(sig.left, [0.0, 0.0, 1.0])
    return np.stack([np.sum(rel * forward, 1), np.sum(rel * sig.left, 1), rel[:, 2]], axis=1)


def detect_strokes(sig: Signals) -> list[Stroke]:
    """Stroke spans and contact times from the paddle kinematics (rule in the module docstring)."""
    fps, v, u = sig.fps, sig.speed, sig.rel_speed
    n = len(v)
    min_rest = max(1, int(round(MIN_REST_S * fps)))
    rests = [(a, b) for a, b in _runs(u <= sig.rest_speed)
             if b - a + 1 >= min_rest or a == 0 or b == n - 1]
    body = _body_frame_paddle(sig)
    where = [body[a:b + 1].mean(axis=0) for a, b in rests]          # paddle pose in each rest
    long_rest = [b - a + 1 >= LONG_REST_S * fps for a, b in rests]
    # moving stretches between rests: (first frame, last frame, index of the rest after)
    moves = [(0 if i == 0 else rests[i - 1][1] + 1, rests[i][0] - 1, i) for i in range(len(rests))]
    moves.append((rests[-1][1] + 1 if rests else 0, n - 1, None))
    moves = [m for m in moves if m[1] >= m[0]]

    def ready_at(rest_i, ready):
        """Is rest ``rest_i`` the ready pose (not a slow-down at a turning point)?"""
        return rest_i is None or long_rest[rest_i] or ready is None or \
            np.linalg.norm(where[rest_i] - ready) <= READY_TOL

    strokes, taken = [], set()
    for m, (a, b, after) in enumerate(moves):
        k = a + int(np.argmax(v[a:b + 1]))
        if v[k] < MIN_STROKE_SPEED or m in taken:
            continue
        before = after - 1 if after is not None else len(rests) - 1
        # the ready pose: the paddle pose of the nearest long rest before the contact
        ref = next((where[i] for i in range(before, -1, -1) if long_rest[i]), None)
        first, last = m, m
        # merge across rests that are not at the ready pose (backswing / follow-through stops)
        while first > 0 and not ready_at(moves[first - 1][2], ref) and \
                (b - moves[first - 1][0]) < MAX_STROKE_S * fps:
            first -= 1
        while last < len(moves) - 1 and not ready_at(moves[last][2], ref) and \
                (moves[last + 1][1] - a) < MAX_STROKE_S * fps:
            last += 1
        taken.update(range(first, last + 1))
        a, b = moves[first][0], moves[last][1]
        k = a + int(np.argmax(v[a:b + 1]))
        a, b = _refine(u, a, -1, fps), _refine(u, b, +1, fps)
        contact = k
        if 0 < k < n - 1:  # parabola through the peak and its neighbours
            den = v[k - 1] - 2 * v[k] + v[k + 1]
            if den < 0:
                contact = k + 0.5 * (v[k - 1] - v[k + 1]) / den
        strokes.append(Stroke(start=a / fps, end=b / fps, contact=float(contact) / fps))
    return strokes


def _refine(u: np.ndarray, i: int, step: int, fps: float) -> int:
    """Move a boundary outwards while the speed keeps falling (at most MAX_REFINE_S)."""
    for _ in range(int(round(MAX_REFINE_S * fps))):
        j = i + step
        if not 0 <= j < len(u) or u[j] >= u[i]:
            break
        i = j
    return i


# ----------------------------------------------------------------------------- classification


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -50, 50)))


def stroke_features(sig: Signals, stroke: Stroke) -> dict:
    """Contact features; the heading frame is the pelvis's at the stroke start (the ready
    stance), before the trunk winds up: "the side of the body" means the stance's side."""
    last = len(sig.speed) - 1
    k = int(np.clip(round(stroke.contact * sig.fps), 0, last))
    k0 = int(np.clip(round(stroke.start * sig.fps), 0, last))
    rel = sig.paddle[k] - sig.hips[k]
    vel = sig.velocity[k]
    speed = float(np.linalg.norm(vel))
    left = sig.left[k0]
    return {"speed": speed, "lateral": float(rel @ left), "lateral_at_contact": float(rel @ sig.left[k]),
            "swing_lateral": float(vel @ left / max(speed, 1e-9)),
            "vertical": float(vel[2] / max(speed, 1e-9)),
            "above_shoulder": float(sig.paddle[k, 2] - sig.shoulder_z[k])}


def stroke_likeness(sig: Signals, stroke: Stroke) -> tuple[float, dict]:
    """How much a detected swing looks like a table-tennis stroke and not walking, running,
    jumping or waving (rule in the module docstring): (probability, the cues)."""
    a = int(np.clip(round(stroke.start * sig.fps), 0, len(sig.speed) - 1))
    b = int(np.clip(round(stroke.end * sig.fps), a, len(sig.speed) - 1)) + 1
    arm = float(sig.rel_speed[a:b].max())
    body = float(sig.hip_speed[a:b].max())
    cues = {"arm_over_body": arm / max(body, MIN_BODY_SPEED),
            "pelvis_rise": float(np.ptp(sig.hips[a:b, 2]))}
    p = _sigmoid((cues["arm_over_body"] - ARM_OVER_BODY) / 0.4) * _sigmoid((MAX_PELVIS_RISE - cues["pelvis_rise"]) / 0.03)
    if sig.free_rel_speed is not None:
        cues["free_over_paddle"] = float(sig.free_rel_speed[a:b].max()) / max(float(sig.hand_rel_speed[a:b].max()), 1e-6)
        p *= _sigmoid((MAX_FREE_HAND - cues["free_over_paddle"]) / 0.08)
    return float(p), cues


def classify(features: dict, registry: SkillRegistry = SKILL_REGISTRY) -> tuple[str, float, dict[str, float]]:
    """(skill, confidence, probability of each skill) from contact features (rule above):
    the side's and the style's votes combined by the registry (SkillRegistry.vote:
    a style a side lacks goes to that side's drive)."""
    v, d, h = features["speed"], features["vertical"], features["above_shoulder"]
    # side: two votes summed as log-odds: where the paddle is, and which way it swings
    p_fore = _sigmoid((SIDE_SPLIT - features["lateral"]) / 0.03 + features["swing_lateral"] / 0.1)
    slow = _sigmoid((PUSH_DRIVE_SPEED - v) / 0.6)
    fast = _sigmoid((v - DRIVE_SMASH_SPEED) / 0.8)
    down, up = _sigmoid(-d / 0.1), _sigmoid(d / 0.1)
    high = _sigmoid(h / 0.05)
    push = slow * down * (1 - high)
    drive = (1 - slow) * (1 - fast) * up * (1 - high)
    smash = fast * down * high
    # 0.05 + ...: every cue votes, but one off cue does not veto a type outright
    push, drive, smash = (0.05 + x for x in (push, drive, smash))
    probs = registry.vote({"forehand": p_fore, "backhand": 1 - p_fore}, {"push": push, "drive": drive, "smash": smash})
    total = sum(probs.values())
    probs = {k: float(p / total) for k, p in probs.items()}
    skill = max(probs, key=probs.get)
    return skill, probs[skill], probs


# ----------------------------------------------------------------------------- labels


def normalise_skill(value, registry: SkillRegistry = SKILL_REGISTRY) -> str:
    """'Forehand Drive', 'forehand-drive', 0 -> 'forehand_drive'; ValueError if unknown."""
    text = str(value).strip()
    if text.isdigit() and int(text) < len(registry):
        return registry.names[int(text)]
    key = text.lower().replace("-", "_").replace(" ", "_")
    if key not in registry:
        raise ValueError(f"unknown skill {value!r} (known: {', '.join(registry.names)})")
    return key


def load_labels(path) -> dict[str, list[dict]]:
    """Labels file (CSV with a header, or JSON list / {"labels": [...]}) -> {clip: [label]}."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        doc = json.loads(path.read_text())
        rows = doc["labels"] if isinstance(doc, dict) else doc
    else:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    out: dict[str, list[dict]] = {}
    for i, row in enumerate(rows, 1):
        try:
            label = {"start": float(row["start"]), "end": float(row["end"]),
                     "skill": normalise_skill(row["skill"]),
                     "contact": float(row["contact"]) if row.get("contact") not in (None, "") else None,
                     "source": "manual"}
            clip = str(row["clip"]).strip()
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: row {i}: {exc} (need clip, start, end, skill)") from None
        if not label["start"] < label["end"]:
            raise ValueError(f"{path}: row {i}: start {label['start']} is not before end {label['end']}")
        out.setdefault(Path(clip).stem.split(".")[0] if clip.endswith((".bvh", ".c3d")) else clip, []).append(label)
    return out


def event_labels(events: list[dict]) -> list[dict]:
    """Skill labels from C3D events: start/contact/end triples, or contact-only marks."""
    out, open_ = [], {}
    for ev in sorted(events, key=lambda e: e["time"]):
        try:
            skill = normalise_skill(ev.get("label", ""))
        except ValueError:
            continue  # gait events (Foot Strike ...) and other annotations
        what = ev.get("description", "").strip().lower()
        key = (skill, ev.get("context", ""))
        if what == "start":
            open_[key] = {"start": ev["time"], "end": None, "contact": None, "skill": skill, "source": "c3d_event"}
        elif what == "contact":
            if key in open_:
                open_[key]["contact"] = ev["time"]
            else:
                out.append({"start": None, "end": None, "contact": ev["time"], "skill": skill,
                            "source": "c3d_event"})
        elif what == "end" and key in open_:
            lab = open_.pop(key)
            lab["end"] = ev["time"]
            if lab["start"] < lab["end"]:
                out.append(lab)
    return out


def _overlaps(stroke: Stroke, lab: dict) -> bool:
    if lab["start"] is None:
        return stroke.start <= lab["contact"] <= stroke.end
    inter = min(stroke.end, lab["end"]) - max(stroke.start, lab["start"])
    return inter > 0.3 * min(stroke.end - stroke.start, lab["end"] - lab["start"])


def apply_labels(strokes: list[Stroke], labels: list[dict], sig: Signals) -> list[Stroke]:
    """Labels win over the automatic result (manual file > C3D events > auto)."""
    strokes = list(strokes)
    for lab in sorted(labels, key=lambda lb: SOURCE_RANK[lb["source"]]):
        hits = [s for s in strokes if _overlaps(s, lab)]
        if any(SOURCE_RANK[s.label_source] < SOURCE_RANK[lab["source"]] for s in hits):
            continue  # a higher-priority label already holds this stroke
        if lab["start"] is None:  # contact-only event: relabel, keep the detected span
            for s in hits:
                s.skill, s.confidence, s.label_source = lab["skill"], 1.0, lab["source"]
            continue
        base_s = hits[0] if hits else Stroke(lab["start"], lab["end"], None)
        contact = lab["contact"]
        if contact is None:
            contact = next((s.contact for s in hits if s.contact is not None
                            and lab["start"] <= s.contact <= lab["end"]), None)
        if contact is None:  # the fastest frame inside the label
            a, b = int(np.ceil(lab["start"] * sig.fps)), int(np.floor(lab["end"] * sig.fps))
            contact = (a + int(np.argmax(sig.speed[a:b + 1]))) / sig.fps if b >= a else None
        new = Stroke(lab["start"], lab["end"], contact, lab["skill"], 1.0, lab["source"],
                     base_s.auto_skill, base_s.auto_confidence, base_s.features)
        strokes = [s for s in strokes if s not in hits] + [new]
    strokes.sort(key=lambda s: s.start)
    # a manual span may reach into a neighbouring automatic one: the label wins
    for prev, cur in zip(strokes, strokes[1:]):
        if cur.start < prev.end:
            if SOURCE_RANK[prev.label_source] <= SOURCE_RANK[cur.label_source]:
                cur.start = prev.end
            else:
                prev.end = cur.start
    return [s for s in strokes if s.end > s.start]


# ----------------------------------------------------------------------------- one clip


def segment_clip(meta: dict, arrays: dict, labels: list[dict] | None = None,
                 use_events: bool = True) -> list[Stroke]:
    """Detect, classify and relabel the strokes of one mocap clip (labels, then C3D events win)."""
    sig = signals_from_clip(meta, arrays)
    strokes = []
    for s in detect_strokes(sig):
        likeness, cues = stroke_likeness(sig, s)
        if likeness < 0.5:      # walking, jumping, waving: no stroke
            log.debug("%s: swing at %.2f s is not a stroke (%s)", meta["clip"], s.start, cues)
            continue
        s.features = {**stroke_features(sig, s), **cues, "stroke_likeness": likeness}
        s.auto_skill, share, _ = classify(s.features)
        s.auto_confidence = share * likeness
        s.skill, s.confidence = s.auto_skill, s.auto_confidence
        strokes.append(s)
    all_labels = list(labels or []) + (event_labels(meta.get("events", [])) if use_events else [])
    return apply_labels(strokes, all_labels, sig) if all_labels else strokes


def segments_meta(meta: dict, strokes: list[Stroke], clip_json: Path | None) -> dict:
    fps, n = float(meta["fps"]), int(meta["n_frames"])
    last = (n - 1) / fps
    rows = []
    for i, s in enumerate(strokes):
        start, end = max(0.0, s.start), min(last, s.end)
        contact = None if s.contact is None else float(np.clip(s.contact, start, end))
        row = {"index": i, "skill": s.skill, "skill_index": SKILL_INDEX[s.skill],
               "start": round(start, 6), "end": round(end, 6),
               "contact": None if contact is None else round(contact, 6),
               "start_frame": int(np.clip(round(start * fps), 0, n - 1)),
               "end_frame": int(np.clip(round(end * fps), 0, n - 1)),
               "label_source": s.label_source, "confidence": round(float(s.confidence), 4)}
        if s.auto_skill:
            row["auto_skill"], row["auto_confidence"] = s.auto_skill, round(float(s.auto_confidence), 4)
        if s.features:
            row["features"] = {k: round(v, 4) for k, v in s.features.items()}
        rows.append(row)
    out = {"clip": meta["clip"], "fps": fps, "n_frames": n, "segments": rows,
           "source_format": meta["source_format"],
           "detector": {"smooth_s": SMOOTH_S, "rest_speed": REST_SPEED, "min_rest_s": MIN_REST_S,
                        "min_stroke_speed": MIN_STROKE_SPEED, "side_split": SIDE_SPLIT,
                        "push_drive_speed": PUSH_DRIVE_SPEED, "drive_smash_speed": DRIVE_SMASH_SPEED}}
    if clip_json is not None:
        out["clip_sha256"], out["source"] = base.sha256_file(clip_json), str(clip_json)
    else:
        out["source"] = meta["clip"]
    return out


# ----------------------------------------------------------------------------- batch


def _find_truth(clip_art) -> dict | None:
    """The fixture ground truth beside the raw capture, if there is one."""
    for rec in clip_art.inputs:
        p = Path(rec["path"])
        truth = p.with_name(p.name.split(".")[0] + ".truth.json")
        if truth.is_file():
            return json.loads(truth.read_text())
    return None


def plot_clip(path: Path, sig: Signals, strokes: list[Stroke], reference: list[dict], title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {name: PLOT_COLOURS[i % len(PLOT_COLOURS)] for i, name in enumerate(SKILLS)}
    t = np.arange(len(sig.speed)) / sig.fps
    fig, ax = plt.subplots(figsize=(max(8, t[-1] / 3), 3.5), dpi=90)
    ax.plot(t, sig.speed, color="k", lw=0.8, label="paddle speed")
    ax.plot(t, sig.rel_speed, color="0.6", lw=0.6, label="relative to pelvis")
    top = max(1.0, float(sig.speed.max()))
    for s in strokes:
        ax.axvspan(s.start, s.end, color=colours[s.skill], alpha=0.25)
        if s.contact is not None:
            ax.axvline(s.contact, color=colours[s.skill], lw=0.8)
        ax.text(s.start, top * 1.02, f"{s.skill.replace('hand_', '.')} {s.confidence:.2f}",
                fontsize=6, rotation=30, color=colours[s.skill])
    for r in reference:
        ax.plot([r["start"], r["end"]], [-0.06 * top] * 2, color=colours[r["skill"]], lw=4, solid_capstyle="butt")
    ax.set_ylim(-0.12 * top, top * 1.25)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("m/s")
    ax.set_title(title + ("   (bars below: truth / labels)" if reference else ""), fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    base.atomic_write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


# Files a capture folder may hold beside the captures (artifacts, labels, notes): not named
# as refused. Anything else that is not .bvh / .c3d (take1.fbx, walk.trc) is named.
_COMPANION_SUFFIXES = {".json", ".npz", ".csv", ".md", ".txt", ".png", ".yaml", ".yml", ".pdf", ".log"}


def _schema_of(path: Path) -> str | None:
    try:
        head = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, OSError, UnicodeDecodeError):
        return None
    return head.get("schema") if isinstance(head, dict) else None


def collect_clips(mocap_dir: Path, out: Path) -> tuple[list[Path], list[tuple[str, str]], int]:
    """mocap_clip JSONs in ``mocap_dir`` plus raw captures ingested into ``out/clips``;
    returns (clip paths, [(file, problem)] refused, number of inputs looked at)."""
    from .ingest import FORMATS, find_inputs, ingest_many

    clips = [p for p in sorted(mocap_dir.glob("*.json")) if _schema_of(p) == "mocap_clip"]
    failed = [(str(p), f"unknown capture format {p.suffix!r} (expected .bvh or .c3d, or a mocap_clip .json)")
              for p in sorted(mocap_dir.iterdir())
              if p.is_file() and not p.name.startswith(".") and p.suffix.lower() not in FORMATS
              and p.suffix.lower() not in _COMPANION_SUFFIXES and p.suffix]   # LICENSE, README: notes
    raw = find_inputs([mocap_dir])
    written, bad = ingest_many(raw, out / "clips") if raw else ([], [])
    return clips + written, failed + bad, len(clips) + len(raw) + len(failed)


def remove_stale(folder: Path, schema: str, keep: set[Path]) -> list[str]:
    """Delete the ``schema`` artifacts (JSON + NPZ) in ``folder`` that this run did not write:
    a reused output folder must hold exactly this run's outputs. Returns the names removed."""
    removed = []
    if not folder.is_dir():
        return removed
    keep = {p.resolve() for p in keep}
    for p in sorted(folder.glob("*.json")):
        if p.resolve() in keep or _schema_of(p) != schema:
            continue
        for q in (p, p.with_suffix(".npz")):
            if q.is_file():
                q.unlink()
        removed.append(p.name)
    return removed


def summarise(rows: list[dict]) -> dict:
    """Per skill count and total duration, one source format per clip (BVH before C3D)."""
    chosen = {}
    for r in rows:
        if r["clip"] not in chosen or r["format"] == "bvh":
            chosen[r["clip"]] = r["format"]
    used = [r for r in rows if chosen[r["clip"]] == r["format"]]
    table = []
    for skill in SKILLS:
        mine = [r for r in used if r["skill"] == skill]
        table.append({"skill_index": SKILL_INDEX[skill], "skill": skill, "count": len(mine),
                      "total_s": round(sum(r["end"] - r["start"] for r in mine), 3)})
    total = sum(t["total_s"] for t in table)
    return {"skills": table, "strokes": len(used), "total_s": round(total, 3),
            "clips": {c: f for c, f in sorted(chosen.items())},
            "paper": f"the paper had {PAPER_MINUTES:g} minutes of mocap over the five skills; "
                     f"this set has {total / 60:.2f} minutes of strokes ({100 * total / 60 / PAPER_MINUTES:.1f}%)"}


def _write_text(path: Path, text: str) -> None:
    base.atomic_write_bytes(path, text.encode())


def _map_summary(meta: dict) -> str:
    """How the paddle and pelvis were found: the joint names used (bvh) or 'markers' (c3d)."""
    if meta["source_format"] != "bvh":
        return "markers"
    found, how = _bvh_joints(meta, None)
    names = meta["joint_names"]
    return f"{how}: hips={names[found['hips']]} r_hand={names[found['r_hand']]}"


def run(mocap_dir, out, labels_path=None, plots=True) -> tuple[list[dict], dict, list[tuple[str, str]]]:
    """Segment every clip; returns (review rows, summary, failures). ``summary["inputs"]``
    counts the inputs looked at, ``summary["clips"]`` the clips segmented (with or without
    strokes); the run's outputs are listed in ``OUT/segment_manifest.json`` and every
    older segments / clip artifact in OUT is removed."""
    mocap_dir, out = Path(mocap_dir), Path(out)
    labels = load_labels(labels_path) if labels_path else {}
    clip_paths, failed, n_inputs = collect_clips(mocap_dir, out)
    rows, written, no_strokes = [], [], []
    names = distinct_names([f"{_clip_name(p)}.{_clip_format(p)}.json" for p in clip_paths])
    for path, stem in progress(list(zip(clip_paths, names)), desc="segment", unit="clip"):
        try:
            art = mocap_clip.load(path)
            meta = art.meta
            strokes = segment_clip(meta, art.arrays, labels.get(meta["clip"]))
            seg_meta = segments_meta(meta, strokes, path)
            seg_meta["map"] = _map_summary(meta)
            fmt = meta["source_format"]
            target = inside(out, f"{stem}.json")     # the clip name comes from data: never a path
            segments_schema.save(target, seg_meta, inputs=[path])
            written.append(target)
        except (SchemaError, ValueError, UnsafePathError) as exc:
            log.error("%s: %s", path, exc)
            failed.append((str(path), str(exc)))
            continue
        if not strokes:
            no_strokes.append(meta["clip"])
        for seg in seg_meta["segments"]:
            rows.append({"clip": meta["clip"], "format": fmt, "stroke": seg["index"], "start": seg["start"],
                         "end": seg["end"], "contact": seg["contact"], "skill": seg["skill"],
                         "label_source": seg["label_source"], "confidence": seg["confidence"],
                         "auto_skill": seg.get("auto_skill", ""), "auto_confidence": seg.get("auto_confidence", ""),
                         "peak_speed": seg.get("features", {}).get("speed", ""), "map": seg_meta["map"]})
        if plots:
            truth = _find_truth(art)
            reference = (truth["strokes"] if truth else
                         [lb for lb in (labels.get(meta["clip"]) or []) + event_labels(meta["events"])
                          if lb["start"] is not None])
            plot_clip(inside(out, "plots", f"{stem}.png"), signals_from_clip(meta, art.arrays),
                      strokes, reference, f"{meta['clip']} ({fmt})")
        log.info("%s: %d strokes -> %s", meta["clip"], len(strokes), target)
    summary = summarise(rows)
    summary["inputs"] = n_inputs
    summary["segmented"] = len(written)
    summary["no_strokes"] = sorted(set(no_strokes))
    summary["refused"] = [{"file": f, "problem": p} for f, p in failed]
    ingested = [p for p in clip_paths if p.parent.resolve() == (out / "clips").resolve()]
    summary["stale_removed"] = (remove_stale(out, "segments", set(written))
                                + [f"clips/{n}" for n in remove_stale(out / "clips", "mocap_clip", set(ingested))])
    columns = ["clip", "format", "stroke", "start", "end", "contact", "skill", "label_source", "confidence",
               "auto_skill", "auto_confidence", "peak_speed", "map"]
    _write_text(out / "review.csv", _csv(columns, rows))
    _write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    _write_text(out / "summary.csv", _csv(["skill_index", "skill", "count", "total_s"], summary["skills"]))
    manifest = {"schema": "segment_manifest", "schema_version": 1, "code_version": base.code_version(),
                "mocap": str(mocap_dir), "segments": [p.name for p in written],
                "clips": [str(p) for p in clip_paths], "refused": summary["refused"],
                "stale_removed": summary["stale_removed"]}
    _write_text(out / "segment_manifest.json", json.dumps(manifest, indent=1) + "\n")
    return rows, summary, failed


def _clip_name(path: Path) -> str:
    """The clip name a mocap_clip JSON holds (its file stem if unreadable: the load will say why)."""
    try:
        return str(json.loads(path.read_text(encoding="utf-8"))["meta"]["clip"])
    except (OSError, ValueError, KeyError, TypeError):
        return path.name.split(".")[0]


def _clip_format(path: Path) -> str:
    try:
        return str(json.loads(path.read_text(encoding="utf-8"))["meta"]["source_format"])
    except (OSError, ValueError, KeyError, TypeError):
        return "clip"


def _csv(columns, rows) -> str:
    import io
    buf = io.StringIO()
    w = csv.DictWriter(buf, columns, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    return buf.getvalue()


def format_summary(summary: dict) -> str:
    lines = [f"{'skill':<16}{'count':>7}{'total s':>10}"]
    for t in summary["skills"]:
        lines.append(f"{t['skill']:<16}{t['count']:>7}{t['total_s']:>10.1f}")
    lines.append(f"{'all':<16}{summary['strokes']:>7}{summary['total_s']:>10.1f}")
    lines.append(summary["paper"])
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.mocap.segment",
                                 description="Cut mocap clips into strokes labelled with the five skills.")
    ap.add_argument("--mocap", default=None, help="folder of .bvh/.c3d captures and/or mocap_clip artifacts "
                                                  "(default: the sample captures, data/sample/mocap)")
    ap.add_argument("--out", default=None, help="output folder (default: data/segments)")
    ap.add_argument("--labels", default=None, help="manual labels, CSV or JSON: clip, start, end, skill")
    ap.add_argument("--no-plots", action="store_true", help="skip the per-clip PNG plots")
    ap.add_argument("-v", "--verbose", action="count", default=0)
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    setup_logging(-1 if args.quiet else args.verbose)
    mocap = Path(args.mocap) if args.mocap else stage_dir("sample_mocap")
    out = Path(args.out) if args.out else stage_dir("segments", create=True)
    if not mocap.is_dir():
        print(f"error: {mocap} is not a folder", file=sys.stderr)
        return EXIT_USAGE
    try:
        rows, summary, failed = run(mocap, out, args.labels, plots=not args.no_plots)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if summary["inputs"] == 0:
        print(f"error: no captures (.bvh, .c3d) or mocap_clip artifacts in {mocap}", file=sys.stderr)
        return EXIT_USAGE
    print(format_summary(summary))
    print(f"wrote {summary['segmented']} clip(s), {len(rows)} stroke(s) to {out} "
          "(review.csv, summary.json, summary.csv, segment_manifest.json, plots/)")
    if summary["no_strokes"]:
        print(f"{len(summary['no_strokes'])} clip(s) with no stroke: {', '.join(summary['no_strokes'])}")
    for path, problem in failed:
        print(f"refused: {path}: {problem}", file=sys.stderr)
    return exit_code(summary["inputs"], len(failed), summary["segmented"])


if __name__ == "__main__":
    raise SystemExit(run_main(main))
