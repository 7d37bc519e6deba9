"""The simulated humanoid: structure, anthropometry, conventions, PD standing."""

import mujoco
import numpy as np
import pytest

from training import humanoid as H


@pytest.fixture(scope="module")
def model():
    return H.build_humanoid_model()


@pytest.fixture(scope="module")
def fixed_model():
    return H.build_humanoid_model(fixed_root=True)


def _rot(axis, a):
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _geom_bottom(model, data, g):
    """Lowest z of a box, sphere or capsule geom."""
    pos, mat, size = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3), model.geom_size[g]
    t = model.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return pos[2] - np.abs(mat[2]) @ size
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return pos[2] - size[0]
    return pos[2] - abs(mat[2, 2]) * size[1] - size[0]   # capsule


def test_structure(model):
    assert model.nbody == 1 + 15
    assert tuple(model.body(i).name for i in range(1, model.nbody)) == H.BODY_NAMES
    types = model.jnt_type
    assert (types == mujoco.mjtJoint.mjJNT_FREE).sum() == 1
    assert (types == mujoco.mjtJoint.mjJNT_HINGE).sum() == 31
    assert model.nu == 31 and model.nq == 7 + 31 and model.nv == 6 + 31
    idx = H.HumanoidIndex.from_model(model)
    assert np.array_equal(idx.actuator_ids, np.arange(31))
    for i, name in enumerate(H.JOINT_NAMES):
        assert model.actuator(i).name == name
        j = model.actuator_trnid[i, 0]
        assert model.joint(j).name == name
        assert np.allclose(model.actuator_ctrlrange[i], model.jnt_range[j])
        assert np.allclose(model.jnt_range[j], H.JOINT_RANGES[i])
        assert model.actuator_gainprm[i, 0] == pytest.approx(H.KP[i])
        assert model.actuator_biasprm[i, 2] == pytest.approx(-H.KV[i])
        assert model.actuator_forcerange[i, 1] == pytest.approx(H.FORCE_LIMITS[i])
    # the left hand has no joint, the right hand the 3-DoF wrist
    assert model.body_jntnum[idx.body_ids[H.BODY_NAMES.index("left_hand")]] == 0
    assert model.body_jntnum[idx.body_ids[H.BODY_NAMES.index("right_hand")]] == 3
    assert H.PD_GAINS.shape == (31, 3) and H.DEFAULT_POSE.shape == (31,)


def test_joint_limits_sane():
    lo, hi = H.JOINT_RANGES.T
    assert np.all(lo < hi) and np.all(np.abs(H.JOINT_RANGES) <= np.pi + 1e-9)
    one_way = {"right_knee", "left_knee", "right_elbow", "left_elbow"}
    for i, n in enumerate(H.JOINT_NAMES):
        if n in one_way:
            continue
        assert lo[i] < 0 < hi[i], n
    for side in ("right", "left"):
        k, e = H.JOINT_NAMES.index(f"{side}_knee"), H.JOINT_NAMES.index(f"{side}_elbow")
        assert lo[k] == 0 and hi[k] > 2.0        # knee flexes positive only
        assert hi[e] == 0 and lo[e] < -2.0       # elbow flexes negative only
    assert np.all(H.DEFAULT_POSE >= lo) and np.all(H.DEFAULT_POSE <= hi)


def test_mass_and_height(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    total = model.body_subtreemass[1]
    assert 60 <= total <= 75
    assert total == pytest.approx(H.TOTAL_MASS)
    head = model.geom("head_geom1").id
    top = data.geom_xpos[head, 2] + model.geom_size[head, 0]
    assert 1.65 <= top <= 1.78
    # feet are flat boxes resting on the floor at the zero pose
    for name in H.FOOT_GEOMS:
        g = model.geom(name).id
        assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        assert _geom_bottom(model, data, g) == pytest.approx(0.0, abs=1e-6)
    # nothing else is below the soles
    idx = H.HumanoidIndex.from_model(model)
    assert min(_geom_bottom(model, data, g) for g in idx.geom_ids
               if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CYLINDER) > -1e-6


def test_paddle(model):
    idx = H.HumanoidIndex.from_model(model)
    hand = idx.body_ids[H.BODY_NAMES.index("right_hand")]
    assert model.site_bodyid[idx.paddle_site_id] == hand
    assert model.site(idx.paddle_site_id).name == H.PADDLE_SITE
    assert model.geom_bodyid[idx.paddle_blade_geom_id] == hand
    hand_only = H.BODY_MASS * H.MASS_FRACTION["hand"]
    assert model.body_mass[hand] - hand_only == pytest.approx(0.18, abs=0.02)
    blade = idx.paddle_blade_geom_id
    assert model.geom_type[blade] == mujoco.mjtGeom.mjGEOM_CYLINDER
    assert 2 * model.geom_size[blade, 0] == pytest.approx(0.155, abs=0.01)
    assert 2 * model.geom_size[blade, 1] == pytest.approx(0.0075, abs=0.001)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    site_mat = data.site_xmat[idx.paddle_site_id].reshape(3, 3)
    blade_mat = data.geom_xmat[blade].reshape(3, 3)
    assert np.allclose(data.site_xpos[idx.paddle_site_id], data.geom_xpos[blade])
    assert np.allclose(site_mat[:, 2], blade_mat[:, 2])          # z = face normal
    # zero pose, arm hanging, palm (forehand face) towards the body midline (+y)
    assert np.allclose(site_mat[:, 2], [0, 1, 0], atol=1e-9)


def test_intrinsic_xyz_convention(model):
    data = mujoco.MjData(model)
    idx = H.HumanoidIndex.from_model(model)
    q = np.zeros(31)
    angles = (0.3, -0.4, 0.5)
    for a, v in zip("xyz", angles):
        q[H.JOINT_NAMES.index(f"abdomen_{a}")] = v
    data.qpos[idx.qpos_adr] = q
    mujoco.mj_forward(model, data)
    expected = _rot("x", angles[0]) @ _rot("y", angles[1]) @ _rot("z", angles[2])
    torso = idx.body_ids[1]
    assert np.allclose(data.xmat[torso].reshape(3, 3), expected)


def test_collision_bits(model):
    def collide(a, b):
        return bool((model.geom_contype[a] & model.geom_conaffinity[b])
                    or (model.geom_contype[b] & model.geom_conaffinity[a]))
    idx = H.HumanoidIndex.from_model(model)
    geoms = idx.geom_ids
    assert not any(collide(a, b) for a in geoms for b in geoms)   # no self-collision
    floor = model.geom("floor").id
    for g in idx.foot_geom_ids:
        assert collide(g, floor)
    # a ball geom would collide with the blade and the body
    ball_type, ball_aff = H.COL_BALL, H.COLLIDES_WITH[H.COL_BALL]
    for g in (idx.paddle_blade_geom_id, idx.foot_geom_ids[0]):
        assert (model.geom_contype[g] & ball_aff) and (ball_type & model.geom_conaffinity[g])
    for bit, mask in H.COLLIDES_WITH.items():     # symmetric table
        for other, omask in H.COLLIDES_WITH.items():
            assert bool(mask & other) == bool(omask & bit)


def test_two_prefixed_humanoids():
    spec = mujoco.MjSpec()
    H.add_humanoid(spec, "a_", pos=(-1.0, 0.0, 0.0))
    H.add_humanoid(spec, "b_", pos=(1.0, 0.0, 0.0), yaw=np.pi)
    holder = spec.worldbody.add_body(name="holder", pos=(0.0, 3.0, 0.0))
    H.add_humanoid(holder, "c_", fixed_root=True)          # attach path
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    a, b, c = (H.HumanoidIndex.from_model(model, p) for p in ("a_", "b_", "c_"))
    assert model.nu == 93
    assert len(set(a.actuator_ids) | set(b.actuator_ids) | set(c.actuator_ids)) == 93
    assert not set(a.qpos_adr) & set(b.qpos_adr)
    assert a.root_qpos_adr >= 0 and c.fixed_root
    assert np.allclose(model.jnt_range[c.joint_ids], H.JOINT_RANGES)
    # b faces -x, a faces +x
    assert np.allclose(data.xmat[a.root_body_id].reshape(3, 3)[:, 0], [1, 0, 0])
    assert np.allclose(data.xmat[b.root_body_id].reshape(3, 3)[:, 0], [-1, 0, 0])
    assert data.xpos[c.root_body_id] == pytest.approx([0.0, 3.0, H.PELVIS_HEIGHT])


def _run(model, seconds):
    data = mujoco.MjData(model)
    idx = H.HumanoidIndex.from_model(model)
    idx.reset(model, data)
    worst = 0.0
    for _ in range(int(round(seconds / model.opt.timestep))):
        mujoco.mj_step(model, data)
        worst = max(worst, np.abs(idx.joint_pos(data) - H.DEFAULT_POSE).max())
    return data, idx, worst


def test_stands_with_root_held(fixed_model):
    data, idx, worst = _run(fixed_model, 5.0)
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert worst < 0.1
    assert np.abs(data.qvel).max() < 0.05


def test_free_root_does_not_explode(model):
    data, idx, _ = _run(model, 1.0)
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert np.abs(data.qvel).max() < 100
    assert data.qpos[idx.root_qpos_adr + 2] > 0.3
