"""Contact extraction with a contact tolerance: near contacts, forces, untouched physics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from contact_gym import contacts as con
from contact_gym.envs import ContactPandaEnv, EnvConfig
from contact_gym.envs.contact_panda import PROPRIO_SLICES
from policies.exploration import OUExplorationPolicy

_XML = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" pos="0 0 0"/>
    <geom name="block" type="box" size="0.1 0.1 0.05" pos="1 0 0.05"/>
    <body name="held_sphere" pos="0 0 1">
      <freejoint/>
      <geom name="sphere" type="sphere" size="0.05" mass="0.2"/>
    </body>
    <body name="held_box" pos="1 0 1">
      <freejoint/>
      <geom name="box" type="box" size="0.03 0.03 0.03" mass="0.2"/>
    </body>
  </worldbody>
</mujoco>
"""

_K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
_T = np.eye(4)  # camera frame = world frame; only projection bookkeeping, not tested here


def _model_and_data():
    model = mujoco.MjModel.from_xml_string(_XML)
    return model, mujoco.MjData(model)


def _extractor(model, held: str, tolerance: float) -> con.ContactExtractor:
    kinds = np.array(["other"] * model.ngeom, dtype=object)
    names = np.array([model.geom(g).name for g in range(model.ngeom)], dtype=object)
    return con.ContactExtractor(model, [model.geom(held).id], kinds, names, tolerance=tolerance)


def _place(model, data, sphere_gap: float, box_gap: float) -> None:
    """Sphere ``sphere_gap`` m above the floor, box ``box_gap`` m above the block."""
    data.qpos[:] = 0
    data.qpos[0:3] = [0, 0, 0.05 + sphere_gap]
    data.qpos[3] = 1
    data.qpos[7:10] = [1, 0, 0.1 + 0.03 + box_gap]
    data.qpos[10] = 1
    mujoco.mj_forward(model, data)


@pytest.mark.parametrize(("held", "partner"), [("sphere", "floor"), ("box", "block")])
def test_near_contact_is_reported_without_force(held, partner):
    model, data = _model_and_data()
    _place(model, data, 0.0005, 0.0005)  # 0.5 mm apart: not touching
    near = _extractor(model, held, 0.001).extract(data, _K, _T, None)
    assert len(near) >= 1 and set(near.partner) == {partner}
    assert np.all(near.force_normal == 0) and np.all(near.force_tangential == 0)
    # The point lies in the gap below the held geom, the normal points up into it.
    held_pos = data.geom_xpos[model.geom(held).id]
    assert np.allclose(near.pos_world[:, 2], [0.00025, 0.10025][held == "box"], atol=3e-4)
    assert np.all(np.abs(near.pos_world[:, :2] - held_pos[:2]) <= 0.03 + 1e-6)
    assert np.all(near.normal[:, 2] > 0.99)
    # Without a tolerance, or farther than it, there is no contact.
    assert len(_extractor(model, held, 0.0).extract(data, _K, _T, None)) == 0
    _place(model, data, 0.002, 0.002)
    assert len(_extractor(model, held, 0.001).extract(data, _K, _T, None)) == 0


def test_touching_contacts_keep_their_force_and_the_model_is_left_alone():
    model, data = _model_and_data()
    _place(model, data, -0.0005, -0.0005)  # pressed 0.5 mm in: active, pushing
    margins = model.geom_margin.copy()
    touching = _extractor(model, "sphere", 0.001).extract(data, _K, _T, None)
    assert len(touching) >= 1 and np.all(touching.force_normal > 0)
    plain = _extractor(model, "sphere", 0.0).extract(data, _K, _T, None)
    assert np.array_equal(touching.pos_world, plain.pos_world)
    assert np.array_equal(touching.force_normal, plain.force_normal)
    assert np.array_equal(model.geom_margin, margins)  # the margin was raised for one call only
    assert touching.total_normal_force == pytest.approx(float(touching.force_normal.sum()))
    assert touching.total_normal_force > 0
    near_only = _extractor(model, "sphere", 0.001)
    _place(model, data, 0.0005, 0.0005)
    near = near_only.extract(data, _K, _T, None)
    assert len(near) >= 1 and near.total_normal_force == 0.0
    empty = con.ContactSet.empty().total_normal_force
    assert empty == 0.0 and isinstance(empty, float)


def test_bad_tolerance_is_rejected():
    model, _ = _model_and_data()
    with pytest.raises(ValueError, match="tolerance"):
        _extractor(model, "sphere", -0.001)
    with pytest.raises(ValueError, match="contact_tolerance"):
        EnvConfig(contact_tolerance=float("nan"))
    with pytest.raises(ValueError, match="contact_tolerance"):
        EnvConfig(contact_tolerance=0.05)


def _rollout(tolerance: float, frames: int = 60) -> tuple[np.ndarray, list]:
    env = ContactPandaEnv(
        width=80, height=60, env_config=EnvConfig(action_mode="tick", contact_tolerance=tolerance)
    )
    obs, _ = env.reset(seed=3001)
    policy = OUExplorationPolicy(seed=1)
    policy.reset(obs["proprio"][PROPRIO_SLICES["ee_pos"]])
    qpos, sets = [], []
    for _ in range(frames):
        _, _, _, _, info = env.step(policy.act(env))
        qpos.append(env.data.qpos.copy())
        sets.append(info["contacts"])
    env.close()
    return np.array(qpos), sets


def test_tolerance_changes_labels_not_physics():
    """Same seed with and without the tolerance: identical motion; the touching contacts
    are the same, and the tolerance only adds force-free near contacts."""
    q0, plain = _rollout(0.0)
    q1, tolerant = _rollout(0.001)
    assert np.array_equal(q0, q1)
    added = 0
    for a, b in zip(plain, tolerant, strict=True):
        pushing = b.force_normal > 0
        assert np.array_equal(
            np.sort(a.force_normal[a.force_normal > 0]), np.sort(b.force_normal[pushing])
        )
        assert len(b) >= len(a)
        added += (len(b) > 0) and (len(a) == 0)
    assert added > 0, "the seed should have frames where the object hovers within 1 mm"


_SHAPES_XML = """
<mujoco>
  <asset>
    <mesh name="wedge" vertex="0 0 0  0.08 0 0  0 0.05 0  0 0 0.03  0.08 0 0.03  0 0.05 0.03"/>
  </asset>
  <worldbody>
    <geom name="plane" type="plane" size="1 1 0.1" pos="0 0 -0.1" euler="5 -3 0"/>
    {bodies}
  </worldbody>
</mujoco>
"""
_SHAPES = {
    "box": 'type="box" size="0.1 0.02 0.01"',
    "cylinder": 'type="cylinder" size="0.03 0.06" pos="0.01 0 0"',
    "capsule": 'type="capsule" size="0.02 0.05"',
    "ellipsoid": 'type="ellipsoid" size="0.06 0.02 0.03"',
    "sphere": 'type="sphere" size="0.04"',
    "mesh": 'type="mesh" mesh="wedge"',
}


def test_pair_bound_never_exceeds_the_true_distance():
    """The bound that lets most frames skip collision detection bounds the separation from
    below: for random poses of each shape against each other and a tilted plane it never
    exceeds ``mj_geomDistance``'s distance (or 0 where the two overlap: penetration depths
    are not bounded, and need not be, as a bound <= 0 never rules a pair out), and it rules
    out most pairs that are more than a few centimetres apart."""
    bodies = "".join(
        f'<body name="{name}"><freejoint/><geom name="{name}" {attrs}/></body>'
        for name, attrs in _SHAPES.items()
    )
    model = mujoco.MjModel.from_xml_string(_SHAPES_XML.format(bodies=bodies))
    data = mujoco.MjData(model)
    ids = [model.geom(name).id for name in ("plane", *_SHAPES)]
    pairs = [(a, b) for a in ids[1:] for b in ids if b != a]
    bounds = con._PairBounds(model, pairs)
    # Without the mesh every box is centred on its geom's frame: the bound's shorter path.
    mesh = model.geom("mesh").id
    primitive = [k for k, pair in enumerate(pairs) if mesh not in pair]
    primitive_bounds = con._PairBounds(model, [pairs[k] for k in primitive])
    assert bounds.off_centre and not primitive_bounds.off_centre
    rng = np.random.default_rng(0)
    fromto = np.zeros(6)
    far, ruled_out = 0, 0
    for _ in range(200):
        for body in range(len(_SHAPES)):
            quat = rng.normal(size=4)
            data.qpos[7 * body : 7 * body + 7] = [*rng.uniform(-0.15, 0.15, 3), *quat]
            data.qpos[7 * body + 3 : 7 * body + 7] /= np.linalg.norm(quat)
        mujoco.mj_kinematics(model, data)
        bound = bounds.lower_bound(data)
        np.testing.assert_allclose(primitive_bounds.lower_bound(data), bound[primitive])
        for k, (a, b) in enumerate(pairs):
            dist = mujoco.mj_geomDistance(model, data, a, b, 10.0, fromto)
            assert bound[k] <= max(dist, 0.0) + 1e-9, (model.geom(a).name, model.geom(b).name)
            far += dist > 0.03
            ruled_out += dist > 0.03 and bound[k] > 0.001
    assert far > 500 and ruled_out > 0.9 * far


def test_skipping_collision_detection_changes_no_contacts(monkeypatch):
    """Frames of a contact-rich scripted book insertion and of OU exploration give the same
    contacts whether or not the pair bound may skip collision detection."""
    from contact_gym.envs.book_insertion import BookInsertionEnv
    from policies.scripted import BookInsertionPolicy

    def contacts_both_ways(env, info):
        ex = env.extractor
        depth = env.render_depth_rgb(False)[1]
        args = (env.data, env.K, env.T_cam_world, depth, env.cfg.visibility_tol)
        fast = ex.extract(*args)
        with monkeypatch.context() as patch:
            patch.setattr(ex._bounds, "lower_bound", lambda d: np.full(len(ex._bounds.held), -1.0))
            slow = ex.extract(*args)
        assert fast == slow
        assert fast == info["contacts"]
        return len(fast) > 0

    env = BookInsertionEnv(width=80, height=60)
    policy = BookInsertionPolicy.for_env(env)
    obs, info = env.reset(seed=5)
    policy.reset()
    book_frames = []
    for _ in range(40):
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        book_frames.append(contacts_both_ways(env, info))
        if terminated or truncated:
            break
    env.close()
    assert sum(book_frames) >= 5, "the insertion should touch the row"

    env = ContactPandaEnv(width=80, height=60, env_config=EnvConfig(action_mode="tick"))
    obs, info = env.reset(seed=3001)
    ou = OUExplorationPolicy(seed=1)
    ou.reset(obs["proprio"][PROPRIO_SLICES["ee_pos"]])
    ou_frames = [contacts_both_ways(env, env.step(ou.act(env))[4]) for _ in range(60)]
    env.close()
    assert 0 < sum(ou_frames) < len(ou_frames)
