"""Observation builders with the paper's layouts (docs/reference.md §3), batched numpy.

Skill level, in the player's local heading frame (origin at the root, x along the
root's facing direction projected on the ground, z up):

    s (226) = [ root height above the floor (1),
                body positions relative to the root (15 x 3),
                body rotations, two axes of each rotation matrix: its x and its
                z column ("tangent and normal", as in ASE) (15 x 6),
                body linear velocities (15 x 3),
                body angular velocities (15 x 3) ]
    blocks in that order, bodies in world.humanoid.BODY_NAMES order (pelvis
    first, so its position entries are always 0; kept for the paper's count).
    Differs from the reference's wording: the paddle position is not in s (226 adds
    up without it); it is in b as ball minus paddle.
    b (9) = [ ball velocity, ball - root, ball - paddle centre ], local frame.
    y (3) = ball - target landing point (x, y, 0 on the table surface), rotated
            into the local frame.

Strategy level, in the table frame:

    o (18) = [ own root position, own paddle position, other player's root,
               other's paddle, ball position, ball velocity ].
    ``mirror=True`` (for the opponent at x > 0) turns the table frame half a
    turn about z (x, y -> -x, -y), so every player sees itself at x < 0.

Positions are body frame origins (MuJoCo xpos); velocities are those of the
body origins, from MuJoCo's cvel.
"""
from __future__ import annotations

import numpy as np

from world import humanoid, scene

S_DIM, B_DIM, Y_DIM, O_DIM = 226, 9, 3, 18
NB = humanoid.NUM_BODIES
S_LAYOUT = {   # slices of s
    "root_height": slice(0, 1),
    "body_pos": slice(1, 1 + 3 * NB),
    "body_rot": slice(1 + 3 * NB, 1 + 9 * NB),
    "body_linvel": slice(1 + 9 * NB, 1 + 12 * NB),
    "body_angvel": slice(1 + 12 * NB, 1 + 15 * NB),
}
assert 1 + 15 * NB == S_DIM


def heading(root_mat: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation about z by the root's heading (yaw of its x axis)."""
    fwd = root_mat[..., :, 0]
    yaw = np.arctan2(fwd[..., 1], fwd[..., 0])
    c, s = np.cos(yaw), np.sin(yaw)
    H = np.zeros(root_mat.shape[:-2] + (3, 3))
    H[..., 0, 0], H[..., 0, 1], H[..., 1, 0], H[..., 1, 1] = c, -s, s, c
    H[..., 2, 2] = 1.0
    return H


def to_local(vec: np.ndarray, H: np.ndarray) -> np.ndarray:
    """World vectors (N, 3) or (N, K, 3) into the heading frame: H^T v."""
    if vec.ndim == 2:
        return (vec[:, None, :] @ H)[:, 0]
    return vec @ H          # row vectors: v^T H = (H^T v)^T


def skill_state(body_pos, body_mat, body_linvel, body_angvel) -> np.ndarray:
    """s (N, 226) from per-body world data (N, 15, 3), (N, 15, 3, 3), (N, 15, 3), (N, 15, 3).

    Body 0 is the root (pelvis)."""
    n = body_pos.shape[0]
    root = body_pos[:, 0]
    H = heading(body_mat[:, 0])
    pos = to_local(body_pos - root[:, None], H)
    rot = np.swapaxes(H, 1, 2)[:, None] @ body_mat          # H^T R
    rot6 = np.concatenate([rot[..., :, 0], rot[..., :, 2]], -1)
    out = np.empty((n, S_DIM))
    out[:, 0] = root[:, 2] - scene.FLOOR_Z
    out[:, S_LAYOUT["body_pos"]] = pos.reshape(n, -1)
    out[:, S_LAYOUT["body_rot"]] = rot6.reshape(n, -1)
    out[:, S_LAYOUT["body_linvel"]] = to_local(body_linvel, H).reshape(n, -1)
    out[:, S_LAYOUT["body_angvel"]] = to_local(body_angvel, H).reshape(n, -1)
    return out


def ball_state(ball_pos, ball_vel, root_pos, root_mat, paddle_pos) -> np.ndarray:
    """b (N, 9): ball velocity, ball - root, ball - paddle, in the local frame."""
    H = heading(root_mat)
    return np.concatenate([to_local(ball_vel, H), to_local(ball_pos - root_pos, H),
                           to_local(ball_pos - paddle_pos, H)], -1)


def target_state(ball_pos, target_xy, root_mat) -> np.ndarray:
    """y (N, 3): ball minus the target landing point (x, y, 0), local frame."""
    target = np.concatenate([target_xy, np.zeros_like(target_xy[:, :1])], -1)
    return to_local(ball_pos - target, heading(root_mat))


MIRROR = np.array([-1.0, -1.0, 1.0])
_MIRROR18 = np.tile(MIRROR, 6)


O_LAYOUT = {   # slices of o, in strategy_obs's order
    "own_root": slice(0, 3),
    "own_paddle": slice(3, 6),
    "other_root": slice(6, 9),
    "other_paddle": slice(9, 12),
    "ball_pos": slice(12, 15),
    "ball_vel": slice(15, 18),
}


def strategy_obs(own_root, own_paddle, other_root, other_paddle, ball_pos, ball_vel,
                 mirror: bool = False) -> np.ndarray:
    """o (N, 18) in the table frame (half-turned for the x > 0 player if mirror)."""
    o = np.concatenate([own_root, own_paddle, other_root, other_paddle, ball_pos, ball_vel], -1)
    if mirror:
        o = o * _MIRROR18
    return o


def body_velocities(cvel, xpos, subtree_com_root):
    """Linear and angular world velocities of body origins from MuJoCo's cvel.

    cvel (N, B, 6) = (angular, linear) at the tree root's subtree com c (N, 3):
    v(p) = v(c) + w x (p - c)."""
    w, v = cvel[..., :3], cvel[..., 3:]
    return v + np.cross(w, xpos - subtree_com_root[:, None]), w
