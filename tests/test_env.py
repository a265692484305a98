"""ContactPanda-v0: API conformance, geometry of contacts and images, determinism, bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import contact_gym  # noqa: F401  (registers the envs)
from contact_gym import camera, control, robot
from contact_gym.envs import ContactPandaEnv, EnvConfig
from contact_gym.envs.contact_panda import PROPRIO_DIM, PROPRIO_SLICES
from contact_gym.scene import SceneConfig
from policies.exploration import OUExplorationPolicy

SMALL = {"width": 80, "height": 60}


@pytest.fixture(scope="module")
def small_env():
    env = ContactPandaEnv(**SMALL)
    yield env
    env.close()


def test_gym_make_and_spaces():
    env = gym.make("ContactPanda-v0", **SMALL, obs_keys=("depth", "rgb", "proprio", "ee_pixel"))
    obs, info = env.reset(seed=1)
    assert set(obs) == {"depth", "rgb", "proprio", "ee_pixel"}
    assert env.observation_space.contains(obs)
    assert obs["depth"].dtype == np.float32 and obs["depth"].shape == (60, 80)
    assert obs["rgb"].dtype == np.uint8 and obs["rgb"].shape == (60, 80, 3)
    for key in ("contacts", "contact_map", "contact_heatmap", "K", "T_cam_world", "held_object"):
        assert key in info
    assert info["contact_map"].shape == (60, 80) and info["contact_map"].dtype == np.uint8
    env.close()


def test_gymnasium_env_checker(small_env):
    check_env(small_env, skip_render_check=True)


def test_target_offset_is_the_impedance_target_minus_the_ee():
    env = ContactPandaEnv(**SMALL, obs_keys=("proprio", "target_offset"))
    check_env(env, skip_render_check=True)
    env.reset(seed=2)
    for _ in range(3):  # full speed down: the target runs ahead of the EE
        obs, _, _, _, info = env.step(np.array([0.0, 0.0, -0.02]))
    ee = obs["proprio"][PROPRIO_SLICES["ee_pos"]]
    np.testing.assert_allclose(obs["target_offset"], info["target_pos"] - ee, atol=1e-6)
    assert obs["target_offset"][2] < -0.005
    env.close()


def test_sb3_env_checker(small_env):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    sb3_check_env(small_env, warn=False)


def test_episode_truncates_after_configured_frames():
    env = ContactPandaEnv(**SMALL, env_config=EnvConfig(episode_seconds=0.5))
    env.reset(seed=0)
    truncations = [env.step(np.zeros(3))[3] for _ in range(5)]
    assert truncations == [False] * 4 + [True]
    env.close()


def _sphere_on_table_env() -> ContactPandaEnv:
    """No clutter; a 12 cm sphere held exactly at the TCP (larger than the finger reach)."""
    scene_cfg = SceneConfig(
        n_objects=0,
        held_shapes=("sphere",),
        size_range=(0.12, 0.12),
        grasp_radius=0.0,
        grasp_z_range=(0.0, 0.0),
        settle_time=0.2,
    )
    env_cfg = EnvConfig(start_radius=(0.5, 0.5), start_angle=(0.1, 0.1), start_height=(0.12, 0.12))
    return ContactPandaEnv(scene_config=scene_cfg, env_config=env_cfg)


def test_analytic_contact_lands_on_its_pixel():
    """A held sphere pressed onto the table touches it right below its centre."""
    env = _sphere_on_table_env()
    env.reset(seed=0)
    contacts = None
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([0.0, 0.0, -0.05]))
        if len(info["contacts"]):
            contacts = info["contacts"]
            break
    assert contacts is not None, "the sphere never reached the table"
    assert set(contacts.partner_kind) == {"table"}
    centre = env.data.geom_xpos[env.info_ids.held_geom]
    expected = np.array([centre[0], centre[1], 0.0])
    assert np.linalg.norm(contacts.pos_world.mean(axis=0) - expected) < 2e-3
    uv, _ = camera.project(expected, env.K, env.T_cam_world)
    assert np.linalg.norm(contacts.pixel.mean(axis=0) - uv[0]) < 1.0
    # Normal points from the table into the held object (up), force is a push.
    assert np.all(contacts.normal[:, 2] > 0.99)
    assert np.all(contacts.force_normal > 0)
    # Seen from above the table, the bottom of a sphere is hidden by the sphere itself.
    assert contacts.in_image.all() and not contacts.visible.any()
    env.close()


def test_rendered_object_centroid_matches_projection():
    """Intrinsics and extrinsics agree with the renderer within a pixel."""
    scene_cfg = SceneConfig(
        n_objects=1,
        env_shapes=("sphere",),
        size_range=(0.04, 0.04),
        spawn_low=(0.55, -0.25, 0.02),
        spawn_high=(0.55, -0.25, 0.02),
        settle_time=0.1,
    )
    env = ContactPandaEnv(scene_config=scene_cfg)
    env.reset(seed=0)
    geom = env.model.body_geomadr[env.info_ids.object_bodies[0]]
    seg = env.renderer.render_segmentation(env.data, env.info_ids.camera, env._groups)
    rows, cols = np.nonzero(seg == geom)
    assert rows.size > 20
    uv, z = camera.project(env.data.geom_xpos[geom], env.K, env.T_cam_world)
    assert np.hypot(cols.mean() - uv[0, 0], rows.mean() - uv[0, 1]) < 1.0
    depth = env._last_depth
    front = depth[int(round(uv[0, 1])), int(round(uv[0, 0]))]
    assert abs(front - (z[0] - 0.02)) < 0.01  # the sphere's front surface, radius 2 cm
    env.close()


def test_camera_conventions():
    cfg = camera.CameraConfig()
    env = ContactPandaEnv(**SMALL)
    env.reset(seed=0)
    T = env.T_cam_world
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    # The camera looks at its lookat point: it projects to the image centre, in front.
    uv, z = camera.project(np.asarray(cfg.lookat), env.K, T)
    assert np.allclose(uv[0], [(80 - 1) / 2, (60 - 1) / 2], atol=1e-6) and z[0] > 0
    # World up appears up in the image (smaller v).
    above, _ = camera.project(np.asarray(cfg.lookat) + [0, 0, 0.1], env.K, T)
    assert above[0, 1] < uv[0, 1]
    pts = np.array([[0.5, 0.1, 0.0], [0.3, -0.2, 0.2]])
    uvs, zs = camera.project(pts, env.K, T)
    assert np.allclose(camera.backproject(uvs, zs, env.K, T), pts, atol=1e-9)
    env.close()


def test_rollout_no_nan_contacts_and_no_gripper_contacts():
    """500 exploration steps: finite observations, frequent contact, never the gripper."""
    env = ContactPandaEnv(width=160, height=120, env_config=EnvConfig(action_mode="tick"))
    policy = OUExplorationPolicy(seed=0)
    robot_bodies = set(robot.robot_body_ids(env.model).tolist())
    frames = with_contact = 0
    seed = 0
    obs, _ = env.reset(seed=seed)
    policy.reset(obs["proprio"][14:17])
    for _ in range(500):
        obs, _, _, truncated, info = env.step(policy.act(env))
        frames += 1
        assert all(np.isfinite(v).all() for v in obs.values())
        assert not info["physics_diverged"]
        contacts = info["contacts"]
        with_contact += len(contacts) > 0
        assert "robot" not in set(contacts.partner_kind)
        # No active MuJoCo contact pairs the held object with any robot body.
        m, d = env.model, env.data
        for c in d.contact[: d.ncon] if d.ncon else []:
            bodies = {int(m.geom_bodyid[c.geom[0]]), int(m.geom_bodyid[c.geom[1]])}
            if env.info_ids.held_body in bodies:
                assert not bodies & robot_bodies
        if truncated:
            seed += 1
            obs, _ = env.reset(seed=seed)
            policy.reset(obs["proprio"][14:17])
    share = with_contact / frames
    print(f"share of frames with extrinsic contact: {share:.1%} over {frames} frames")
    assert share > 0.03
    env.close()


def test_bad_actions(small_env):
    small_env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        small_env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="inf"):
        small_env.step(np.array([np.inf, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        small_env.step(np.zeros(4))
    before = small_env.controller.target_pos(small_env.data)
    small_env.step(np.array([10.0, 0.0, 0.0]))
    moved = small_env.controller.target_pos(small_env.data) - before
    assert moved[0] == pytest.approx(small_env.action_space.high[0], abs=1e-9)


def test_step_before_reset_raises():
    env = ContactPandaEnv(**SMALL)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))
    env.close()


def test_physics_divergence_truncates_without_corrupt_frame(small_env):
    small_env.reset(seed=0)
    m, d = small_env.model, small_env.data
    body = small_env.info_ids.object_bodies[0]
    dof = m.jnt_dofadr[m.body_jntadr[body]]
    d.qvel[dof : dof + 6] = 1e12
    obs, _, _, truncated, info = small_env.step(np.zeros(3))
    assert truncated and info["physics_diverged"]
    assert all(np.isfinite(v).all() for v in obs.values())


def test_bad_configuration_is_rejected():
    with pytest.raises(ValueError, match="obs_keys"):
        ContactPandaEnv(obs_keys=("depth", "lidar"))
    with pytest.raises(ValueError, match="action_mode"):
        EnvConfig(action_mode="joint")
    with pytest.raises(ValueError, match="size_range"):
        SceneConfig(size_range=(0.3, 0.1))
    with pytest.raises(ValueError, match="render_mode"):
        ContactPandaEnv(render_mode="human")
    with pytest.raises(ValueError, match="camera image size must be positive, got 0x240"):
        ContactPandaEnv(width=0)  # 0 is a size, not "the default"
    for bad in (0.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="episode_seconds must be positive and finite"):
            EnvConfig(episode_seconds=bad)


@pytest.mark.parametrize(
    ("config", "field", "value", "message"),
    [
        (SceneConfig, "table_friction", 0.0, "must be positive"),
        (SceneConfig, "spawn_low", (0.2, float("nan"), 0.1), "must be finite"),
        (SceneConfig, "settle_time", -1.0, "must be at least 0"),
        (camera.CameraConfig, "position", (1.35, float("inf"), 0.8), "must be finite"),
        (camera.CameraConfig, "max_depth", 0.0, "must be positive"),
        (control.ImpedanceConfig, "stiffness_pos", float("nan"), "must be finite"),
        (control.ImpedanceConfig, "max_force", -60.0, "must be positive"),
        (control.ImpedanceConfig, "damping_ratio", -1.0, "must be at least 0"),
        (robot.RobotConfig, "torque_limits", np.full(7, -1.0), "must be positive"),
        (robot.RobotConfig, "joint_damping", float("nan"), "must be finite"),
        (EnvConfig, "heatmap_sigma", float("nan"), "must be finite"),
        (EnvConfig, "target_low", (0.2, float("-inf"), 0.0), "must be finite"),
        (EnvConfig, "max_tick_displacement", 0.0, "must be positive"),
    ],
)
def test_configs_name_a_number_no_physics_could_use(config, field, value, message):
    with pytest.raises(ValueError, match=rf"{config.__name__}\.{field} {message}"):
        config(**{field: value})
    config()  # the defaults pass


_DETERMINISM_SCRIPT = """
import hashlib, json, numpy as np
from contact_gym.envs import ContactPandaEnv, EnvConfig
from policies.exploration import OUExplorationPolicy
env = ContactPandaEnv(width=80, height=60, env_config=EnvConfig(action_mode="tick"))
obs, info = env.reset(seed=7)
policy = OUExplorationPolicy(seed=7)
policy.reset(obs["proprio"][14:17])
h = hashlib.sha256()
for _ in range(30):
    obs, _, _, _, info = env.step(policy.act(env))
    for k in sorted(obs):
        h.update(obs[k].tobytes())
    h.update(info["contacts"].pos_world.tobytes())
    h.update(info["contact_map"].tobytes())
print(json.dumps({"hash": h.hexdigest(), "n": int(len(info["contacts"]))}))
"""


def test_determinism_across_processes():
    runs = [
        json.loads(
            subprocess.run(
                [sys.executable, "-c", _DETERMINISM_SCRIPT],
                check=True,
                capture_output=True,
                text=True,
            )
            .stdout.strip()
            .splitlines()[-1]
        )
        for _ in range(2)
    ]
    assert runs[0] == runs[1]


def test_different_seeds_give_different_scenes(small_env):
    small_env.reset(seed=1)
    a = small_env.held_object_info()
    small_env.reset(seed=2)
    b = small_env.held_object_info()
    assert a != b


def test_held_object_never_collides_with_robot_by_construction(small_env):
    small_env.reset(seed=0)
    m = small_env.model
    held = small_env.info_ids.held_geom
    for g in range(m.ngeom):
        if int(m.geom_bodyid[g]) in set(robot.robot_body_ids(m).tolist()):
            collides = (m.geom_contype[g] & m.geom_conaffinity[held]) or (
                m.geom_contype[held] & m.geom_conaffinity[g]
            )
            assert not collides, mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)


@pytest.mark.parametrize("geometry", ["collision", "visual"])
def test_images_show_each_finger_by_its_mesh_and_never_its_pad_capsules(geometry):
    """The pads' 26 collision geoms still collide but are never drawn (each one a draw call
    on a CPU rasterizer); in both geometry kinds one massless mesh per finger is drawn."""
    env = ContactPandaEnv(**SMALL, camera_config=camera.CameraConfig(**SMALL, geometry=geometry))
    env.reset(seed=0)
    m, drawn = env.model, set(env._groups)
    assert robot.GROUP_UNRENDERED not in drawn
    for name in robot.FINGER_BODIES:
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(name).id]
        colliding = [g for g in geoms if m.geom_contype[g] or m.geom_conaffinity[g]]
        shown = [g for g in geoms if m.geom_group[g] in drawn]
        assert len(colliding) >= 2
        assert all(m.geom_group[g] == robot.GROUP_UNRENDERED for g in colliding)
        assert len(shown) == 1
        g = shown[0]
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0
    env.close()


def test_depth_does_not_depend_on_rendering_rgb():
    """The same state gives the same depth image whether RGB is rendered with it or not
    (transparent geoms would be skipped by the colour pass's depth writes)."""
    with_rgb = ContactPandaEnv(**SMALL, obs_keys=("depth", "rgb", "proprio", "ee_pixel"))
    depth_only = ContactPandaEnv(**SMALL)
    a, _ = with_rgb.reset(seed=4)
    b, _ = depth_only.reset(seed=4)
    assert np.array_equal(a["proprio"], b["proprio"])
    np.testing.assert_allclose(a["depth"], b["depth"], atol=1e-4)
    with_rgb.close()
    depth_only.close()


def test_depth_does_not_depend_on_multisampling():
    """MSAA changes RGB edges only: the depth pass reads one sample, not an average."""
    envs = [
        ContactPandaEnv(camera_config=camera.CameraConfig(width=160, height=120, msaa_samples=s))
        for s in (0, 4)
    ]
    obs = [e.reset(seed=5)[0] for e in envs]
    action = np.zeros(envs[0].action_space.shape, np.float32)
    action[0] = 0.5
    for _ in range(3):
        np.testing.assert_array_equal(obs[0]["depth"], obs[1]["depth"])
        obs = [e.step(action)[0] for e in envs]
    assert (obs[0]["depth"] > 0).mean() > 0.5
    for e in envs:
        e.close()
    for bad in ({"msaa_samples": 3}, {"curve_stacks": 1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            camera.CameraConfig(**bad)


def test_depth_noise_changes_only_the_sensed_depth():
    clean = ContactPandaEnv(width=160, height=120)
    noisy = ContactPandaEnv(width=160, height=120, env_config=EnvConfig(depth_noise="tof"))
    again = ContactPandaEnv(width=160, height=120, env_config=EnvConfig(depth_noise="tof"))
    outs = [env.reset(seed=4) for env in (clean, noisy, again)]
    action = np.array([0.0, 0.0, -0.03])
    for _ in range(6):  # the held object touches down in frame 5 of this seed
        outs = [env.step(action) for env in (clean, noisy, again)]
    (o_c, *_, i_c), (o_n, *_, i_n), (o_a, *_, i_a) = outs
    # The scene, the robot and the labels do not depend on the sensor noise ...
    assert len(i_c["contacts"]) > 0
    assert np.array_equal(o_c["proprio"], o_n["proprio"])
    assert i_c["contacts"] == i_n["contacts"]
    assert np.array_equal(i_c["contact_map"], i_n["contact_map"])
    # ... the depth does, within the observation space, the same for the same seed.
    assert not np.array_equal(o_c["depth"], o_n["depth"])
    assert noisy.observation_space["depth"].contains(o_n["depth"])
    assert np.array_equal(o_n["depth"], o_a["depth"])
    assert np.array_equal(noisy._last_depth, o_n["depth"])  # what Im2ContactObservation reads
    assert not np.array_equal(noisy.render_object_reference(), clean.render_object_reference())
    for env in (clean, noisy, again):
        env.close()
    with pytest.raises(ValueError, match="unknown depth-noise preset"):
        EnvConfig(depth_noise="kinect")


def test_joint_velocity_noise_changes_only_the_observed_velocities():
    std = 0.05
    configs = (EnvConfig(), EnvConfig(joint_velocity_noise_std=std))
    configs += (configs[1], EnvConfig(depth_noise="tof", joint_velocity_noise_std=std))
    envs = [ContactPandaEnv(width=160, height=120, env_config=cfg) for cfg in configs]
    tof = ContactPandaEnv(width=160, height=120, env_config=EnvConfig(depth_noise="tof"))
    outs = [env.reset(seed=4) for env in (*envs, tof)]
    action = np.array([0.0, 0.0, -0.03])
    for _ in range(6):  # the held object touches down in frame 5 of this seed
        outs = [env.step(action) for env in (*envs, tof)]
    (clean, *_, i_c), (noisy, *_, i_n), (again, *_), (both, *_), (o_tof, *_) = outs
    qvel = PROPRIO_SLICES["qvel"]
    rest = np.r_[0 : qvel.start, qvel.stop : PROPRIO_DIM]
    # The robot, the scene and the labels do not depend on the noise, only the velocities ...
    assert len(i_c["contacts"]) > 0 and i_c["contacts"] == i_n["contacts"]
    assert np.array_equal(clean["proprio"][rest], noisy["proprio"][rest])
    assert np.array_equal(clean["depth"], noisy["depth"])
    error = noisy["proprio"][qvel] - clean["proprio"][qvel]
    assert 0.2 * std < np.abs(error).mean() < 3 * std
    # ... the same for the same seed, and the depth noise is as it is without it.
    assert np.array_equal(noisy["proprio"], again["proprio"])
    assert np.array_equal(both["proprio"], noisy["proprio"])
    assert np.array_equal(both["depth"], o_tof["depth"])
    # Fresh every frame: the next frame's error is another draw.
    step = [env.step(action)[0]["proprio"][qvel] for env in envs[:2]]
    assert not np.allclose(step[1] - step[0], error, atol=std / 10)
    for env in (*envs, tof):
        env.close()
    for bad in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="joint_velocity_noise_std must be a finite std"):
            EnvConfig(joint_velocity_noise_std=bad)
