"""Pinhole camera of a broadcast view, calibrated from the ITTF table.

Model. Table frame (docs/reference.md §2, ``world.scene``): origin at the centre
of the playing surface, x along the long edge, y across, z up, surface z = 0.
A point X maps to the camera as Xc = R X + t, then x = Xc[:2] / Xc[2] and, with
the OpenCV distortion (k1, k2, p1, p2, k3; missing ones are 0), to pixels
u = fx x' + cx, v = fy y' + cy. Pixel centres sit at integer coordinates
(OpenCV), so the image centre is ((width - 1) / 2, (height - 1) / 2).

Camera file (JSON, or YAML for .yaml/.yml), one object:
    width, height   image size in px (required)
    fx              focal length in px (required); fy defaults to fx
    cx, cy          principal point in px, default the image centre
    dist            list of 0-5 OpenCV distortion coefficients, default []
    rvec or R       rotation table -> camera: Rodrigues vector (3) or 3x3 matrix
    t               translation table -> camera (3), metres
Example: {"width": 1280, "height": 720, "fx": 1900, "rvec": [1.9, 0, 0],
"t": [0, 0.4, 7.5]}. Errors name the file and the field.

Calibration (``calibrate_from_table``): the table's named keypoints
(``TABLE_KEYPOINTS``) seen in one image, the focal length unknown (square
pixels, principal point fixed at the image centre unless given). The focal
length is found by a 1-D search: for each f on a log grid, PnP (SQPnP) gives
the pose and its reprojection error; the best few f seed a Levenberg-Marquardt
refinement of (f, rvec, t[, k1]) on the reprojection error. Only upright
poses (``Camera.upright``: the image's down is the world's down) are kept:
the table's corners are coplanar, and seen from afar (a long lens behind an
end) the mirror pose, rolled over behind the other end, fits them as well or,
with one corner mis-detected, better; every pose PnP gives at a grid focal
length (both of IPPE's for coplanar points) is tried and the rolled ones are
dropped, before and after the refinement. A grid is used
rather than the closed form from the table plane's homography because that one
degenerates when a table edge is parallel to the image plane (the end-on view).
``track_camera`` refines a previous camera on new keypoints (slow pan, tilt,
zoom), warm-started, by default with the camera centre held fixed (a broadcast
camera turns on its head).
"""
from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from world.scene import NET_HEIGHT, NET_OVERHANG, TABLE_LENGTH, TABLE_WIDTH

_HL, _HW = TABLE_LENGTH / 2, TABLE_WIDTH / 2
_POST_Y = _HW + NET_OVERHANG

# Named 3D keypoints of the ITTF table (table frame, m). "xneg" is the agent's
# end (x < 0), "ypos" the side at y > 0.
TABLE_KEYPOINTS: dict[str, tuple[float, float, float]] = {
    "corner_xneg_yneg": (-_HL, -_HW, 0.0),
    "corner_xneg_ypos": (-_HL, _HW, 0.0),
    "corner_xpos_yneg": (_HL, -_HW, 0.0),
    "corner_xpos_ypos": (_HL, _HW, 0.0),
    "centre_line_xneg": (-_HL, 0.0, 0.0),      # ends of the centre line, on the end lines
    "centre_line_xpos": (_HL, 0.0, 0.0),
    "side_net_yneg": (0.0, -_HW, 0.0),         # middle of the side lines, under the net
    "side_net_ypos": (0.0, _HW, 0.0),
    "net_post_top_yneg": (0.0, -_POST_Y, NET_HEIGHT),
    "net_post_top_ypos": (0.0, _POST_Y, NET_HEIGHT),
    "net_top_yneg": (0.0, -_HW, NET_HEIGHT),   # net top edge above the side lines
    "net_top_ypos": (0.0, _HW, NET_HEIGHT),
}

F_GRID = np.geomspace(200.0, 20000.0, 60)      # px: focal lengths tried by the search


def project_points(fx, fy, cx, cy, R, t, dist, X) -> np.ndarray:
    """``Camera.project`` of the camera (fx, fy, cx, cy, R, t, dist) without
    building one: the calibrations' least squares call it thousands of times a
    shot, and a Camera per call cost more than the projection."""
    Xc = np.asarray(X, float) @ R.T + t
    z = Xc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = Xc[..., 0] / z
        y = Xc[..., 1] / z
    if len(dist) and np.any(dist[:5]):
        d = np.zeros(5)
        d[:len(dist)] = dist[:5]
        k1, k2, p1, p2, k3 = d
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x, y = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
    uv = np.empty(z.shape + (2,))
    uv[..., 0] = fx * x + cx
    uv[..., 1] = fy * y + cy
    uv[z <= 0] = np.nan
    return uv


def project_params(p, fy_over_fx, cx, cy, dist, X) -> np.ndarray:
    """``project_points`` of the parameter vector p = (f, rvec (3), t (3)) the
    calibrations' least squares solve for (fy = f * fy_over_fx)."""
    R = cv2.Rodrigues(np.asarray(p[1:4], float).reshape(3, 1))[0]
    f = float(p[0])
    return project_points(f, f * fy_over_fx, float(cx), float(cy), R, np.asarray(p[4:7], float), dist, X)


class CameraFileError(ValueError):
    """A camera file that cannot be read or has a bad field."""


class CalibrationError(ValueError):
    """Keypoints that cannot calibrate a camera (too few, unknown labels, NaN)."""


@dataclasses.dataclass
class Camera:
    """Intrinsics (fx, fy, cx, cy, dist) and extrinsics (R, t: table -> camera)."""
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    R: np.ndarray
    t: np.ndarray
    dist: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        self.R = np.asarray(self.R, float).reshape(3, 3)
        self.t = np.asarray(self.t, float).reshape(3)
        self.dist = np.asarray(self.dist, float).reshape(-1)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def rvec(self) -> np.ndarray:
        return cv2.Rodrigues(self.R)[0].reshape(3)

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the table frame."""
        return -self.R.T @ self.t

    @property
    def upright(self) -> bool:
        """Whether the image's down points down in the world (the camera's y axis,
        R's second row, has a negative z): every broadcast camera is. Four nearly
        coplanar points seen from afar also fit the mirror pose, rolled over
        and behind the other end of the table; that one is not upright."""
        return bool(self.R[1, 2] < 0.0)

    @classmethod
    def from_params(cls, width, height, f, rvec, t, dist=(), cx=None, cy=None) -> "Camera":
        cx = (width - 1) / 2 if cx is None else cx
        cy = (height - 1) / 2 if cy is None else cy
        R = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0]
        return cls(int(width), int(height), float(f), float(f), float(cx), float(cy), R, t, dist)

    @classmethod
    def look_at(cls, eye, target, f, width=1280, height=720, dist=()) -> "Camera":
        """A camera at ``eye`` looking at ``target`` (table frame), image up ~ +z."""
        eye, target = np.asarray(eye, float), np.asarray(target, float)
        zc = target - eye
        zc /= np.linalg.norm(zc)
        xc = np.cross(zc, (0.0, 0.0, 1.0))     # image right
        xc /= np.linalg.norm(xc)
        yc = np.cross(zc, xc)                   # image down
        R = np.stack([xc, yc, zc])
        return cls(width, height, f, f, (width - 1) / 2, (height - 1) / 2, R, -R @ eye, dist)

    def to_camera(self, X) -> np.ndarray:
        """Points (..., 3) in the table frame to the camera frame."""
        return np.asarray(X, float) @ self.R.T + self.t

    def project(self, X) -> np.ndarray:
        """Pixels (..., 2) of table-frame points (..., 3); NaN behind the camera."""
        return project_points(self.fx, self.fy, self.cx, self.cy, self.R, self.t, self.dist, X)

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "dist": self.dist.tolist(),
                "rvec": self.rvec.tolist(), "t": self.t.tolist()}


# --------------------------------------------------------------------------
# Camera files.
def _number(path, d, key, default=None, positive=False):
    if key not in d:
        if default is None:
            raise CameraFileError(f"{path}: field {key!r} is missing")
        return default
    val = d[key]
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
        raise CameraFileError(f"{path}: field {key!r} must be a finite number, got {val!r}")
    if positive and val <= 0:
        raise CameraFileError(f"{path}: field {key!r} must be positive, got {val!r}")
    return float(val)


def _vector(path, d, key, shape):
    try:
        arr = np.asarray(d[key], dtype=float)
    except (TypeError, ValueError):
        raise CameraFileError(f"{path}: field {key!r} must be numbers of shape {shape}, got {d[key]!r}") from None
    if arr.shape != shape:
        raise CameraFileError(f"{path}: field {key!r} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise CameraFileError(f"{path}: field {key!r} has non-finite values")
    return arr


def camera_from_dict(d, path="<camera>") -> Camera:
    """A Camera from the file format above; CameraFileError names ``path`` and the field."""
    if not isinstance(d, Mapping):
        raise CameraFileError(f"{path}: expected an object with the camera fields, got {type(d).__name__}")
    width = _number(path, d, "width", positive=True)
    height = _number(path, d, "height", positive=True)
    if width != int(width) or height != int(height):
        raise CameraFileError(f"{path}: fields 'width' and 'height' must be whole numbers of pixels")
    fx = _number(path, d, "fx", positive=True)
    fy = _number(path, d, "fy", fx, positive=True)
    cx = _number(path, d, "cx", (width - 1) / 2)
    cy = _number(path, d, "cy", (height - 1) / 2)
    dist = np.zeros(0)
    if d.get("dist") is not None:
        if not isinstance(d["dist"], list):
            raise CameraFileError(f"{path}: field 'dist' must be a list of numbers, got {d['dist']!r}")
        dist = _vector(path, d, "dist", (len(d["dist"]),))
        if len(dist) > 5:
            raise CameraFileError(f"{path}: field 'dist' has {len(dist)} coefficients, at most 5 (k1 k2 p1 p2 k3)")
    if "rvec" in d and "R" in d:
        raise CameraFileError(f"{path}: give one of the fields 'rvec' and 'R', not both")
    if "rvec" in d:
        R = cv2.Rodrigues(_vector(path, d, "rvec", (3,)).reshape(3, 1))[0]
    elif "R" in d:
        R = _vector(path, d, "R", (3, 3))
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
            raise CameraFileError(f"{path}: field 'R' is not a rotation matrix (orthonormal, det +1)")
    else:
        raise CameraFileError(f"{path}: field 'rvec' (or 'R') is missing")
    if "t" not in d:
        raise CameraFileError(f"{path}: field 't' is missing")
    t = _vector(path, d, "t", (3,))
    return Camera(int(width), int(height), fx, fy, cx, cy, R, t, dist)


def _is_yaml(path: Path) -> bool:
    return path.suffix.lower() in (".yaml", ".yml")


def load_camera(path) -> Camera:
    """Read a JSON or YAML (.yaml/.yml) camera file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise CameraFileError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        if _is_yaml(path):
            import yaml
            d = yaml.safe_load(text)
        else:
            d = json.loads(text)
    except Exception as exc:   # yaml and json raise different types
        kind = "YAML" if _is_yaml(path) else "JSON"
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CameraFileError(f"{path}: not valid {kind} ({msg})") from None
    return camera_from_dict(d, path)


def save_camera(camera: Camera, path) -> None:
    """Write the camera file (YAML for .yaml/.yml, else JSON), atomically."""
    from data_schemas.base import atomic_write_bytes
    path = Path(path)
    d = camera.to_dict()
    if _is_yaml(path):
        import yaml
        text = yaml.safe_dump(d, sort_keys=False)
    else:
        text = json.dumps(d, indent=2) + "\n"
    atomic_write_bytes(path, text.encode())


# --------------------------------------------------------------------------
# Per-frame cameras of a shot: the CSV that a labelled clip is scored against.
CAMERAS_COLUMNS = ["frame", "fx", "fy", "cx", "cy", "k1", "rx", "ry", "rz", "tx", "ty", "tz"]


def cameras_csv(cameras: Mapping[int, Camera]) -> str:
    """CSV text, one row per frame (the video's frame index from 0, in
    order): intrinsics (px), k1 (OpenCV's first radial coefficient), the
    table-to-camera rotation vector (Rodrigues) and translation (m), OpenCV
    convention (Xc = R X + t, x right, y down, z forward; table frame as the
    module doc). Only k1 is written: the calibration fits no other term; a
    camera with another non-zero term is refused (ValueError) rather than
    written wrong."""
    lines = [",".join(CAMERAS_COLUMNS)]
    for frame in sorted(cameras):
        cam = cameras[frame]
        if (cam.dist[1:] != 0).any():
            raise ValueError(f"frame {frame}: distortion {cam.dist.tolist()} has terms beyond k1")
        k1 = float(cam.dist[0]) if len(cam.dist) else 0.0
        r, t = cam.rvec, cam.t
        lines.append(f"{int(frame)},{cam.fx:.4f},{cam.fy:.4f},{cam.cx:.4f},{cam.cy:.4f},{k1:.8g},"
                     f"{r[0]:.9f},{r[1]:.9f},{r[2]:.9f},{t[0]:.6f},{t[1]:.6f},{t[2]:.6f}")
    return "\n".join(lines) + "\n"


def read_cameras_csv(path, width: int, height: int) -> dict[int, Camera]:
    """Frame -> Camera from a ``cameras_csv`` file (the image size is not in
    it). CameraFileError names the file, the line and the problem."""
    import csv
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CameraFileError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows or [c.strip() for c in rows[0]] != CAMERAS_COLUMNS:
        raise CameraFileError(f"{path}: the header must be {','.join(CAMERAS_COLUMNS)}")
    out: dict[int, Camera] = {}
    for n, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(CAMERAS_COLUMNS):
            raise CameraFileError(f"{path}: line {n}: {len(row)} fields, expected {len(CAMERAS_COLUMNS)}")
        try:
            vals = [float(c) for c in row]
        except ValueError:
            raise CameraFileError(f"{path}: line {n}: not a number in {row!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise CameraFileError(f"{path}: line {n}: non-finite value")
        frame = vals[0]
        if frame != int(frame) or frame < 0:
            raise CameraFileError(f"{path}: line {n}: frame must be a whole number >= 0, got {row[0]!r}")
        if int(frame) in out or (out and int(frame) < max(out)):
            raise CameraFileError(f"{path}: line {n}: frame {int(frame)} repeated or out of order")
        fx, fy, cx, cy, k1 = vals[1:6]
        if fx <= 0 or fy <= 0:
            raise CameraFileError(f"{path}: line {n}: focal lengths must be positive")
        R = cv2.Rodrigues(np.array(vals[6:9]).reshape(3, 1))[0]
        out[int(frame)] = Camera(int(width), int(height), fx, fy, cx, cy, R, np.array(vals[9:12]),
                                 np.array([k1]) if k1 != 0 else np.zeros(0))
    return out


# --------------------------------------------------------------------------
# Calibration.
@dataclasses.dataclass
class Calibration:
    """A calibrated camera and its reprojection errors (px) on the keypoints used."""
    camera: Camera
    rms_px: float
    max_px: float
    residuals_px: np.ndarray     # (N,) per keypoint
    labels: list[str]


def _keypoints(image_points, labels) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(N, 3) table points, (N, 2) pixels and the labels, checked."""
    if isinstance(image_points, Mapping):
        labels = list(image_points)
        image_points = [image_points[k] for k in labels]
    if labels is None:
        raise CalibrationError("labels are needed when image_points is not a mapping label -> (u, v)")
    labels = list(labels)
    uv = np.asarray(image_points, float)
    if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) != len(labels):
        raise CalibrationError(f"image_points must be (N, 2) with one label each; got {uv.shape} "
                               f"and {len(labels)} labels")
    unknown = [k for k in labels if k not in TABLE_KEYPOINTS]
    if unknown:
        raise CalibrationError(f"unknown keypoint label(s) {unknown}; known: {', '.join(TABLE_KEYPOINTS)}")
    if len(set(labels)) != len(labels):
        raise CalibrationError("a keypoint label appears twice")
    if not np.isfinite(uv).all():
        raise CalibrationError("image_points has NaN or infinite values (drop the unseen keypoints)")
    X = np.array([TABLE_KEYPOINTS[k] for k in labels], float)
    return X, uv, labels


def _camera_of(p, width, height, cx, cy, fit_k1) -> Camera:
    """The camera of parameters p = (f, rvec, t[, k1])."""
    return Camera.from_params(width, height, p[0], p[1:4], p[4:7], (p[7],) if fit_k1 else (), cx, cy)


def _project_params(p, X, width, height, cx, cy, fit_k1):
    """``_camera_of(p, ...).project(X)``, the same numbers without the Camera."""
    return project_params(p, 1.0, cx, cy, np.asarray((p[7],) if fit_k1 else (), float), X)


def _refine(p0, X, uv, size, cx, cy, fit_k1, fixed_centre=None):
    """LM refinement of (f, rvec, t[, k1]) (or (f, rvec[, k1]) about a fixed centre)."""
    w, h = size

    def unpack(q):
        if fixed_centre is None:
            return q
        R = cv2.Rodrigues(q[1:4].reshape(3, 1))[0]
        return np.concatenate([q[:4], -R @ fixed_centre, q[4:]])

    def res(q):
        pred = _project_params(unpack(q), X, w, h, cx, cy, fit_k1)
        r = (pred - uv).ravel()
        return np.where(np.isfinite(r), r, 1e4)       # behind the camera: a large error

    q0 = p0 if fixed_centre is None else np.concatenate([p0[:4], p0[7:]])
    method = "lm" if 2 * len(X) >= len(q0) else "trf"
    sol = least_squares(res, q0, method=method, x_scale="jac", max_nfev=400)
    return unpack(sol.x), sol


def _calibration(cam: Camera, X, uv, labels) -> Calibration:
    """cam with its reprojection errors on the keypoints X seen at uv."""
    err = np.linalg.norm(cam.project(X) - uv, axis=1)
    err = np.where(np.isfinite(err), err, np.inf)
    return Calibration(cam, float(np.sqrt(np.mean(err ** 2))), float(err.max()), err, labels)


def calibrate_from_table(image_points, labels: Sequence[str] | None = None, image_size=(1280, 720),
                         fit_k1: bool = False, principal_point=None) -> Calibration:
    """Calibrate a camera from table keypoints in one image, focal length unknown.

    image_points: (N, 2) pixels with ``labels`` (names of ``TABLE_KEYPOINTS``),
    or a mapping label -> (u, v). image_size: (width, height). At least 4
    keypoints, not all on one line; ``fit_k1`` (radial distortion) needs 6.
    principal_point: (cx, cy), default the image centre. Square pixels.
    Returns a Calibration (camera, rms_px, max_px, per-point residuals) of an
    upright camera (``Camera.upright``); CalibrationError when none fits."""
    X, uv, labels = _keypoints(image_points, labels)
    w, h = image_size
    cx, cy = ((w - 1) / 2, (h - 1) / 2) if principal_point is None else principal_point
    if len(X) < 4:
        raise CalibrationError(f"{len(X)} keypoints; the table calibration needs at least 4")
    if np.linalg.matrix_rank(X - X.mean(0), tol=1e-6) < 2 or np.linalg.matrix_rank(uv - uv.mean(0), tol=1e-3) < 2:
        raise CalibrationError("the keypoints lie on one line; they cannot fix a camera")
    if fit_k1 and len(X) < 6:
        raise CalibrationError(f"fitting k1 needs at least 6 keypoints, got {len(X)}")
    # 1-D search over f: the poses from PnP at each f, scored by reprojection
    # error; coplanar points have two (IPPE), of which only upright ones count
    planar = bool(np.ptp(X[:, 2]) < 1e-9)
    flags = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_SQPNP
    scored, rolled = [], 0
    for f in F_GRID:
        K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
        try:
            n, rvecs, tvecs, _ = cv2.solvePnPGeneric(X, uv, K, None, flags=flags)
        except cv2.error:
            continue
        for rvec, tvec in zip(rvecs[:n], tvecs[:n]):
            p = np.concatenate([[f], np.ravel(rvec), np.ravel(tvec)])
            cam = _camera_of(p, w, h, cx, cy, False)
            if not cam.upright:
                rolled += 1
                continue
            err = cam.project(X) - uv
            if np.isfinite(err).all():
                scored.append((float(np.sum(err ** 2)), p))
    if not scored:
        raise CalibrationError("no upright camera pose fits the keypoints (check the labels)" if rolled else
                               "no camera pose fits the keypoints (check the labels)")
    scored.sort(key=lambda s: s[0])
    best = None
    for _, p in scored[:3]:           # the grid's best few f, each refined
        p0 = np.concatenate([p, [0.0]]) if fit_k1 else p
        p1, _ = _refine(p0, X, uv, (w, h), cx, cy, fit_k1)
        if p1[0] <= 0:
            continue
        cam = _camera_of(p1, w, h, cx, cy, fit_k1)
        if not cam.upright:           # the refinement rolled over to the mirror pose
            rolled += 1
            continue
        res = _calibration(cam, X, uv, labels)
        if best is None or res.rms_px < best.rms_px:
            best = res
    if best is None:
        raise CalibrationError("the camera refinement rolled the camera over (not upright)" if rolled else
                               "the camera refinement failed (negative focal length)")
    return best


def track_camera(prev_camera: Camera, image_points, labels: Sequence[str] | None = None,
                 fixed_centre: bool = True, fit_focal: bool = True) -> Calibration:
    """Refine ``prev_camera`` on this frame's table keypoints (slow camera motion).

    Warm-started from the previous camera, so a few keypoints suffice.
    fixed_centre: keep the camera centre (pan, tilt, zoom on a head; then 2
    keypoints with the focal length, else 3); else the pose is free (needs 3,
    4 with the focal length). The principal point and distortion are kept."""
    X, uv, labels = _keypoints(image_points, labels)
    c = prev_camera
    n_unknown = (3 if fixed_centre else 6) + (1 if fit_focal else 0)
    if 2 * len(X) < n_unknown:
        raise CalibrationError(f"{len(X)} keypoints cannot fix {n_unknown} unknowns (pose"
                               f"{'' if fixed_centre else ' and position'}{' and focal' if fit_focal else ''})")
    dist = c.dist
    fy_over_fx = c.fy / c.fx

    def cam_of(p):
        cam = Camera.from_params(c.width, c.height, p[0], p[1:4], p[4:7], dist, c.cx, c.cy)
        cam.fy = cam.fx * fy_over_fx
        return cam

    centre = c.centre

    def unpack(q):
        f = q[0] if fit_focal else c.fx
        rv = q[1:4] if fit_focal else q[0:3]
        if fixed_centre:
            t = -cv2.Rodrigues(rv.reshape(3, 1))[0] @ centre
        else:
            t = q[4:7] if fit_focal else q[3:6]
        return np.concatenate([[f], rv, t])

    def res(q):
        # cam_of(p).project(X) without the Camera
        r = (project_params(unpack(q), fy_over_fx, c.cx, c.cy, dist, X) - uv).ravel()
        return np.where(np.isfinite(r), r, 1e4)

    q0 = np.concatenate([[c.fx] if fit_focal else [], c.rvec, [] if fixed_centre else c.t])
    method = "lm" if 2 * len(X) >= len(q0) else "trf"
    sol = least_squares(res, q0, method=method, x_scale="jac", max_nfev=200)
    return _calibration(cam_of(unpack(sol.x)), X, uv, labels)
