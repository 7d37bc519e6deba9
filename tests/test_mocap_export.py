"""Export of retargeted motions as a BVH of the sim humanoid: read back by our own BVH
reader and by a separate evaluator of the BVH format written here (so a convention the
writer and our reader got wrong together does not pass), every body lands where the
motion's forward kinematics put it, turned as it is turned."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data_schemas import base
from data_schemas.skills import SKILL_INDEX
from pipeline.fixtures.skeleton import Skeleton
from pipeline.fixtures.strokes import StrokeSynthesizer
from pipeline.mocap.bvh import read_bvh
from pipeline.mocap.retarget.clip import retarget_clip
from pipeline.mocap.retarget.export import humanoid_bvh_text, write_humanoid_bvh
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid
from world import humanoid

FPS = 120


@pytest.fixture(scope="module")
def motion():
    skel = Skeleton(1.75)
    take = StrokeSynthesizer(skel, np.random.default_rng([2, 0, 0])).build_clip(["forehand_drive"], FPS)
    n, J = len(take.time), len(skel.names)
    quat = Rotation.from_matrix(take.world_rot.reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(n, J, 4)
    meta = {"clip": "take", "source_format": "bvh", "fps": FPS, "n_frames": n, "up_axis": "z", "events": [],
            "joint_names": list(skel.names), "parents": skel.parents.tolist()}
    clip = base.Artifact("mocap_clip", meta, {"joint_positions": take.world_pos.astype(np.float32),
                                              "joint_rotations": quat.astype(np.float32)})
    s = take.strokes[0]
    seg = {"index": 0, "skill": s.skill, "skill_index": SKILL_INDEX[s.skill], "start_frame": int(s.start * FPS),
           "end_frame": int(s.end * FPS)}
    sim = SimHumanoid()
    return sim, retarget_clip(clip, [seg], sim=sim)[0][0]


def test_bvh_round_trip(motion, tmp_path):
    sim, m = motion
    path = write_humanoid_bvh(tmp_path / "take.bvh", sim, m.source, FPS)
    clip = read_bvh(path)
    assert clip.meta["fps"] == pytest.approx(FPS) and clip.meta["joint_names"] == list(_bvh_order(path))
    assert clip.meta["source_units"] == "cm" and clip.meta["source_up_axis"] == "y"
    names = clip.meta["joint_names"]
    got = clip.arrays["joint_positions"]
    want = m.source["body_pos"][:, [humanoid.BODY_NAMES.index(b) for b in names]]
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=2e-4)     # 0.2 mm: the file's 5 decimals of cm and degrees


def test_bvh_text_is_well_formed(motion):
    sim, m = motion
    text = humanoid_bvh_text(sim, m.source, FPS)
    head, motion_part = text.split("MOTION\n")
    assert head.count("{") == head.count("}") and head.count("End Site") == 5
    rows = motion_part.strip().splitlines()[2:]
    assert len(rows) == len(m.source["dof_pos"])
    assert all(len(r.split()) == 6 + 3 * (humanoid.NUM_BODIES - 1) for r in rows)


def _elementary(axis: str, degrees: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation about one BVH axis by the given angles."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    rows = {"X": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
            "Y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
            "Z": [[c, -s, zero], [s, c, zero], [zero, zero, one]]}[axis]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def _evaluate_bvh(text: str):
    """World joint positions and rotations per frame of a BVH text, from the format alone:
    a joint's world rotation is its parent's times its channels' rotations composed in the
    order they are listed; its position the parent's plus the parent's rotation of its
    OFFSET (plus the root's position channels). Returns names, (N, J, 3), (N, J, 3, 3), fps."""
    head, motion = text.split("MOTION")
    tokens = head.split()
    joints, stack, k = [], [], 0
    while k < len(tokens):
        tok = tokens[k]
        if tok in ("ROOT", "JOINT"):
            joints.append({"name": tokens[k + 1], "parent": stack[-1] if stack else -1})
            k += 2
        elif tok == "End":      # End Site: its brace block, no channels
            stack.append(None)
            k += 2
        elif tok == "{":
            if stack and stack[-1] is None and tokens[k - 1] == "Site":
                k += 1
                continue
            stack.append(len(joints) - 1)
            k += 1
        elif tok == "}":
            stack.pop()
            k += 1
        elif tok == "OFFSET":
            if stack[-1] is not None:
                joints[-1]["offset"] = np.array([float(x) for x in tokens[k + 1:k + 4]])
            k += 4
        elif tok == "CHANNELS":
            n = int(tokens[k + 1])
            joints[-1]["channels"] = tokens[k + 2:k + 2 + n]
            k += 2 + n
        else:
            k += 1
    lines = motion.strip().splitlines()
    fps = 1.0 / float(lines[1].split(":")[1])
    values = np.array([[float(x) for x in line.split()] for line in lines[2:]])
    n = len(values)
    pos, rot = np.zeros((n, len(joints), 3)), np.zeros((n, len(joints), 3, 3))
    column = 0
    for j, joint in enumerate(joints):
        local, offset = np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), np.broadcast_to(joint["offset"], (n, 3)).copy()
        for channel in joint["channels"]:
            v = values[:, column]
            column += 1
            if channel.endswith("position"):
                offset[:, "XYZ".index(channel[0])] += v
            else:
                local = local @ _elementary(channel[0], v)
        if joint["parent"] < 0:
            pos[:, j], rot[:, j] = offset, local
        else:
            p = joint["parent"]
            pos[:, j] = pos[:, p] + np.einsum("nij,nj->ni", rot[:, p], offset)
            rot[:, j] = rot[:, p] @ local
    assert column == values.shape[1]
    return [j["name"] for j in joints], pos, rot, fps


def test_bvh_read_by_a_separate_evaluator(motion):
    """Positions (0.2 mm) and orientations (0.01 degrees) of every body, leaves included."""
    sim, m = motion
    names, pos, rot, fps = _evaluate_bvh(humanoid_bvh_text(sim, m.source, FPS))
    assert fps == pytest.approx(FPS) and sorted(names) == sorted(humanoid.BODY_NAMES)
    to_table = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])   # BVH (X, Y, Z) = table (y, z, x)
    order = [humanoid.BODY_NAMES.index(b) for b in names]
    np.testing.assert_allclose(pos @ to_table.T / 100.0, m.source["body_pos"][:, order], atol=2e-4)
    want = Rotation.from_quat(m.source["body_quat"][:, order].reshape(-1, 4), scalar_first=True).as_matrix()
    got = (to_table @ rot @ to_table.T).reshape(-1, 3, 3)
    angle = np.degrees(Rotation.from_matrix(np.swapaxes(got, -1, -2) @ want).magnitude())
    assert angle.max() < 0.01, angle.max()
    # the motion moves: a check that passes on a standing pose would prove little
    assert np.ptp(m.source["body_pos"][:, humanoid.BODY_NAMES.index("right_hand")], axis=0).max() > 0.3


def _bvh_order(path):
    return [line.split()[1] for line in path.read_text().splitlines() if line.strip().startswith(("ROOT", "JOINT"))]
