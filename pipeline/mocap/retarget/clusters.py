"""CAST-style marker clusters: landmarks rebuilt from the rigid cluster on their segment.

In a CAST protocol (calibrated anatomical system technique) each limb segment carries a
rigid plate or wand cluster of 3-4 markers (``RTH1..RTH4`` on the thigh, ``RSK1..`` on the
shank, ``RUA1..`` on the upper arm, ``RFA1..`` on the forearm); the anatomical landmarks at
the joints (epicondyles, malleoli, wrist styloids) are recorded in a static stretch only,
or now and then. A landmark is a fixed point in its segment's cluster frame, so its
offset there, calibrated on the frames where both were seen, places it in every frame
the cluster is seen. The Plug-in-Gait map then finds its joint centres as usual.

Clusters are found by name (side, segment code, an index: ``RTH1``, ``L_SK_2``,
``RUA3``, ``ArmR1``) and kept only where the geometry says rigid (every pairwise distance
steady within ``RIGID_TOLERANCE_M``) and not on a line; a marker that wobbles on the skin
is dropped from its cluster. A landmark that its calibration frames do not keep at one
place in the cluster frame (``MAX_LANDMARK_SPREAD_M``) is not on that segment (a name
clash: a hand set's thumb markers ``RTH1..``) and is left alone.
"""
from __future__ import annotations

import re

import numpy as np

from pipeline.mocap.retarget.maps import MARKER_ALIASES

# Segment codes in cluster marker names -> the cluster's segment.
SEGMENT_CODES = {
    "thigh": ("TH", "THI", "THIGH", "FEM"),
    "shank": ("SK", "SH", "SHK", "SHANK", "TIB"),
    "upper_arm": ("UA", "UPA", "ARM", "HUM"),
    "forearm": ("FA", "FRM", "FARM", "FORE", "RAD"),
}
# Plug-in-Gait landmarks each cluster carries (names after maps.MARKER_ALIASES). FIN sits
# on the hand, rigid with the forearm only while the wrist does not flex: rebuilt from
# the forearm cluster it keeps the calibrated wrist angle.
LANDMARKS = {"thigh": ("KNE",), "shank": ("ANK",), "upper_arm": ("ELB",), "forearm": ("WRA", "WRB", "WRI", "FIN")}
RIGID_TOLERANCE_M = 0.005      # std of a pairwise distance in a rigid cluster (skin and noise)
MIN_SPREAD_M = 0.01            # markers must span a plane: second singular value of the shape
MIN_CALIBRATION_FRAMES = 3     # frames with the landmark and the cluster both seen
MAX_LANDMARK_SPREAD_M = 0.04   # 90th percentile of the calibration frames' landmark distance
                               # from its offset in the cluster frame: past it, not on that
                               # segment (skin over a real epicondyle: 15-18 mm; another limb: metres)

# Segment words, for names like ``ArmR1`` / ``ForearmL3`` / ``RightThigh2`` (segment word,
# side, index, in either order).
SEGMENT_WORDS = {"thigh": ("THIGH", "FEMUR", "UPPERLEG"), "shank": ("SHANK", "TIBIA", "LOWERLEG", "CALF"),
                 "upper_arm": ("ARM", "UPPERARM", "HUMERUS"), "forearm": ("FOREARM", "LOWERARM")}

_NAME = re.compile(r"^([LR])_?([A-Z]+?)_?(\d{1,2})$")
_WORD_NAME = re.compile(r"^(?:(LEFT|RIGHT)_?)?([A-Z]+?)_?(L|R|LEFT|RIGHT)?_?(\d{1,2})$")


def find_clusters(m: dict) -> dict:
    """Cluster markers by name: {(side 'L'/'R', segment): [marker names, sorted]} with at
    least three markers; geometry is checked by ``rigid_members``."""
    code_to_segment = {code: seg for seg, codes in SEGMENT_CODES.items() for code in codes}
    word_to_segment = {word: seg for seg, words in SEGMENT_WORDS.items() for word in words}
    found: dict = {}
    for name in m:
        hit = _NAME.match(name)
        if hit and hit.group(2) in code_to_segment:
            found.setdefault((hit.group(1), code_to_segment[hit.group(2)]), []).append(name)
            continue
        hit = _WORD_NAME.match(name)
        if hit and hit.group(2) in word_to_segment and bool(hit.group(1)) != bool(hit.group(3)):
            side = (hit.group(1) or hit.group(3))[0]
            found.setdefault((side, word_to_segment[hit.group(2)]), []).append(name)
    return {key: sorted(names) for key, names in found.items() if len(names) >= 3}


def rigid_members(m: dict, names: list[str]) -> list[str]:
    """The members of a candidate cluster that move rigidly together: drop the marker whose
    distances to the others vary most until every pair is steady; [] if fewer than three
    remain or they lie on a line."""
    names = list(names)
    while len(names) >= 3:
        pts = np.stack([m[n] for n in names], axis=1)              # (N, k, 3)
        seen = np.isfinite(pts).all(axis=-1)
        spread = np.zeros((len(names), len(names)))
        for a in range(len(names)):
            for b in range(a + 1, len(names)):
                both = seen[:, a] & seen[:, b]
                if both.sum() < MIN_CALIBRATION_FRAMES:
                    spread[a, b] = spread[b, a] = np.inf
                    continue
                d = np.linalg.norm(pts[both, a] - pts[both, b], axis=-1)
                spread[a, b] = spread[b, a] = d.std()
        if spread.max() <= RIGID_TOLERANCE_M:
            full = seen.all(axis=1)
            if not full.any():
                return []
            shape = pts[np.flatnonzero(full)[0]]
            if np.linalg.svd(shape - shape.mean(axis=0), compute_uv=False)[1] < MIN_SPREAD_M:
                return []
            return names
        names.pop(int(np.argmax(np.where(np.isfinite(spread), spread, 1e9).sum(axis=1))))
    return []


def kabsch(ref: np.ndarray, pts: np.ndarray, seen: np.ndarray):
    """Per-frame rigid pose (R (N, 3, 3), t (N, 3)) taking the cluster shape ``ref`` (k, 3)
    onto the markers ``pts`` (N, k, 3), using the markers ``seen`` (N, k) in each frame;
    ``ok`` (N,) where at least three were seen. Least squares (Kabsch), all frames at once."""
    w = seen.astype(float)
    count = w.sum(axis=1)
    ok = count >= 3
    wn = w / np.maximum(count, 1.0)[:, None]
    x = np.where(seen[..., None], pts, 0.0)
    cx = np.einsum("nk,nki->ni", wn, x)
    cr = np.einsum("nk,ki->ni", wn, ref)
    H = np.einsum("nk,nki,nkj->nij", w, ref[None] - cr[:, None], x - cx[:, None])
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2)
    flip = np.where(np.linalg.det(V @ np.swapaxes(U, 1, 2)) < 0.0, -1.0, 1.0)   # a rotation, not a mirror
    V[:, :, 2] *= flip[:, None]
    R = V @ np.swapaxes(U, 1, 2)
    t = cx - np.einsum("nij,nj->ni", R, cr)
    return R, t, ok


def cluster_shape(pts: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """The cluster's rigid shape (k, 3): the first fully seen frame, then the mean of every
    fully seen frame brought onto it (averages the marker noise out)."""
    full = np.flatnonzero(seen.all(axis=1))
    ref = pts[full[0]] - pts[full[0]].mean(axis=0)
    R, t, _ = kabsch(ref, pts[full], seen[full])
    back = np.einsum("nji,nkj->nki", R, pts[full] - t[:, None])    # R^T (p - t)
    shape = back.mean(axis=0)
    return shape - shape.mean(axis=0)


def _landmark_key(m: dict, side: str, name: str):
    """The clip's marker for a Plug-in-Gait landmark: its own name or an alias."""
    for cand in (f"{side}{name}", *MARKER_ALIASES.get(f"{side}{name}", ())):
        if cand in m:
            return cand
    return None


def _normalised(m: dict) -> dict:
    return {k.split(":")[-1].upper(): np.asarray(v, float) for k, v in m.items()}


def rebuild_landmarks(m: dict, static: dict | None = None) -> tuple[dict, list[str], dict]:
    """Landmarks filled in from their segment's cluster wherever the cluster is seen and the
    landmark is not. ``static``: the markers of a static calibration trial of the same
    subject and marker set (name -> (M, 3)); its frames calibrate the landmark offsets
    (with the trial's own frames where the landmark was seen), and a landmark the trial
    does not have at all is added. Returns the markers (name -> (N, 3), names upper-cased
    without a subject prefix; the input is not changed), notes on what was rebuilt, and
    the clusters found ({"R thigh": [markers]}), for the report and for naming what is
    missing."""
    m = _normalised(m)
    static = _normalised(static) if static else {}
    n = len(next(iter(m.values()))) if m else 0
    notes, used = [], {}
    for (side, segment), names in sorted(find_clusters(m).items()):
        members = rigid_members(m, names)
        if not members:
            notes.append(f"{side}{SEGMENT_CODES[segment][0]} markers {'/'.join(names)} not a rigid cluster, unused")
            continue
        used[f"{side} {segment}"] = members
        pts = np.stack([m[k] for k in members], axis=1)
        seen = np.isfinite(pts).all(axis=-1)
        ref = cluster_shape(pts, seen)
        R, t, ok = kabsch(ref, pts, seen)
        cal = None
        if all(k in static for k in members):   # the static trial's poses of the same cluster shape
            spts = np.stack([static[k] for k in members], axis=1)
            sR, st, sok = kabsch(ref, spts, np.isfinite(spts).all(axis=-1))
            cal = (sR, st, sok)
        for landmark in LANDMARKS[segment]:
            key = _landmark_key(m, side, landmark)
            skey = _landmark_key(static, side, landmark) if cal else None
            if key is None and skey is None:
                continue
            p = m[key] if key is not None else np.full((n, 3), np.nan)
            have = np.isfinite(p).all(axis=-1)
            calib = have & ok
            missing = ~have & ok
            local = [np.einsum("nji,nj->ni", R[calib], p[calib] - t[calib])]   # R^T (p - t)
            if skey is not None:
                sp = static[skey]
                scal = np.isfinite(sp).all(axis=-1) & cal[2]
                local.append(np.einsum("nji,nj->ni", cal[0][scal], sp[scal] - cal[1][scal]))
            local = np.concatenate(local)
            if len(local) < MIN_CALIBRATION_FRAMES or not missing.any():
                continue
            offset = np.median(local, axis=0)
            spread = float(np.percentile(np.linalg.norm(local - offset, axis=-1), 90))
            if spread > MAX_LANDMARK_SPREAD_M:   # it does not ride on this cluster (a name clash: thumb markers)
                notes.append(f"{key or skey} does not move with {'/'.join(members)} ({spread * 1000:.0f} mm), "
                             "not rebuilt")
                continue
            p = p.copy()
            p[missing] = np.einsum("nij,j->ni", R[missing], offset) + t[missing]
            key = key if key is not None else skey
            m[key] = p
            source = f"{int(calib.sum())} + static {len(local) - int(calib.sum())}" if skey else f"{int(calib.sum())}"
            notes.append(f"{key} from {'/'.join(members)} ({source} calibration frames)")
    return m, notes, used
