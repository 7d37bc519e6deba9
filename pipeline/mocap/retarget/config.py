"""Retarget settings (IK weights and budget, filtering, contact thresholds) and its error type."""
from __future__ import annotations

from dataclasses import dataclass, field

TRAIN_FPS = 30.0


class RetargetError(ValueError):
    """Bad input for retargeting: names the clip and the problem."""


@dataclass
class RetargetConfig:
    """IK weights and budget. Costs are per metre (position) and per radian (orientation)."""

    train_fps: float = TRAIN_FPS
    iterations: int = 1             # IK iterations per frame after the first (warm start): at
                                    # 120 Hz one Gauss-Newton step tracks as well as two (bench/)
    iteration_rate_hz: float = 60.0  # slower sources move more per frame: they get at least
                                     # ceil(this / fps) iterations (30 Hz: 2)
    first_iterations: int = 40      # iterations on a segment's first frame, from the default pose
    first_tolerance: float = 1e-3   # ... stopped once a step moves no coordinate more than this
                                    # (rad or m; 0 = always all): the lead-in tracks on from there
    lead_in_s: float = 0.25         # solving starts this long before a segment (the ready pose,
                                    # where the IK has one solution) and tracks into the stroke;
                                    # a cold start inside a swing can land on another IK branch
    damping: float = 1e-3           # Levenberg-Marquardt damping of the QP
    posture_cost: float = 1e-2      # pull towards the default pose (resolves redundancy)
    smooth_cost: float = 0.0        # optional pull towards the previous frame's joint angles
                                    # (trades tracking and start independence for smoothness;
                                    # > 0: a cold start not converged in first_iterations goes on
                                    # as many steps again, damped by it)
    position_cost: dict = field(default_factory=lambda: {
        "pelvis": 10.0, "right_lower_arm": 2.0, "left_lower_arm": 2.0, "right_hand": 4.0,
        "left_hand": 2.0, "right_shin": 2.0, "left_shin": 2.0, "right_foot": 8.0, "left_foot": 8.0,
        "paddle": 8.0})
    orientation_cost: dict = field(default_factory=lambda: {
        "pelvis": 3.0, "torso": 2.0, "head": 0.5, "right_hand": 1.0, "left_hand": 0.3,
        "right_foot": 1.0, "left_foot": 1.0, "paddle": 1.0})
    max_joint_speed: float = 30.0   # rad/s per limb: a faster step (the IK jumping to another
                                    # branch of a hinge chain near its gimbal lock) is slowed down
    marker_cutoff_hz: float = 15.0  # zero-phase low-pass of C3D markers (4th-order Butterworth,
                                    # forward-backward); 0 = off. BVH joints are used as they are.
    arm_capture_blend: float = 1.0  # 0: elbow / hand targets from bone directions (sim lengths);
                                    # 1: at the uniformly scaled capture; between: part way
    knee_capture_blend: float = 1.0  # the same for the knees
    foot_capture_blend: float = 1.0  # the same for the ankles across the floor (their height keeps
                                     # the floor mapping): a capture's wider hips keep its stance
    reach_margin: float = 0.98      # hand targets within this fraction of the sim arm's length of
                                    # the shoulder target (0 = off): no elbow chatter on long arms
    pelvis_from_hips: bool = True   # the pelvis keypoint at the sim pelvis origin's place above
                                    # the source hip joints, not at the source root joint
    body_scale: str = "legs"        # the one uniform scale of the capture (targets and measure):
                                    # "legs" (sim leg length / capture's), "height" (legs + trunk),
                                    # "segments" (least squares over the segment lengths),
                                    # "rest" (similarity fit of the rest pose; C3D: "segments"),
                                    # or "chains": the root path, pelvis and legs by the legs, each
                                    # segment of the trunk, neck, shoulders and arms to the sim's
                                    # length, root outward (targets.chain_scaled)
    capture_position_cost: dict = field(default_factory=dict)
                                    # bodies whose position task is at the scaled capture itself
                                    # (not at the sim's rigid offset from its parent), with this
                                    # cost per metre, added to position_cost: e.g. the torso, head,
                                    # shoulders and hips, which the default leaves to orientation
    reach_at_sim: float = 0.0       # hand targets within this fraction of the sim arm's length of
                                    # the sim's own shoulder, each IK step (0 = off); with the
                                    # shoulders tracked at the capture, where reach_margin's
                                    # rigid shoulder target is not where the sim's shoulder goes
    solve: str = "default"          # which preset the weights above come from (SOLVES), recorded
                                    # in the quality report
    contact_height: float = 0.03    # m above the flat-foot height: a foot below it and
    contact_speed: float = 0.3      # slower than this (m/s, horizontal) is in contact

    @classmethod
    def for_solve(cls, solve: str = "default", **fields) -> "RetargetConfig":
        """The settings of one of SOLVES, then ``fields`` on top."""
        if solve not in SOLVES:
            raise ValueError(f"unknown solve {solve!r} ({', '.join(SOLVES)})")
        cfg = cls(solve=solve)
        for name, value in SOLVES[solve].items():
            if isinstance(value, dict):   # a cost table: these entries changed, the rest kept
                getattr(cfg, name).update(value)
            else:
                setattr(cfg, name, value)
        for name, value in fields.items():
            setattr(cfg, name, value)
        return cfg


# Presets of the solve (RetargetConfig.for_solve, `--solve`). "capture": the capture's own
# torso (spine point), head, shoulder and hip points as position tasks, the hands kept
# within reach of where the sim's shoulders are, the trunk's orientation tasks weak, a pull
# to the previous frame against the elbow and neck chatter that then comes: nearer the
# capture than the default on short-trunked subjects (docs/results/2026-12-24-mocap-real.md,
# eighth session), a little slower, and a cold start inside a stroke takes longer to forget
# where it began (the lead-in covers it).
SOLVES = {
    "default": {},
    "capture": {
        "capture_position_cost": {"torso": 4.0, "head": 4.0, "right_upper_arm": 4.0, "left_upper_arm": 4.0,
                                  "right_thigh": 4.0, "left_thigh": 4.0},
        "orientation_cost": {"pelvis": 0.5, "torso": 0.2, "head": 0.1},
        "reach_margin": 0.0, "reach_at_sim": 0.98, "posture_cost": 3e-3, "smooth_cost": 0.2,
    },
}
