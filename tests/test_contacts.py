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
