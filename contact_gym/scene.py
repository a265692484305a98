"""Randomized tabletop scenes (im2contact Appendix A) composed with :class:`mujoco.MjSpec`.

World frame = robot base frame (z up, x forward over the table); the table top is the plane
z = 0. A scene is described by plain data (:class:`SceneSample`) drawn by
:func:`sample_scene` from a seeded generator, then compiled by :func:`build_scene`; the same
sample always gives the same model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from contact_gym import robot
from contact_gym.camera import CameraConfig, add_camera
from contact_gym.config_checks import check_values

SHAPES_ENV = ("box", "cylinder")
SHAPES_HELD = ("box", "cylinder", "sphere")
HELD_BODY = "held_object"
HELD_GEOM = "held_object_geom"
TABLE_GEOM = "table"
FLOOR_GEOM = "floor"
FLOOR_HALF_THICKNESS = 0.05  # m; the floor box's top face is at SceneConfig.floor_height
TARGET_BODY = "ee_target"
TARGET_SITE = "ee_target_site"


@dataclass
class SceneConfig:
    """Scene randomization, following im2contact Appendix A unless noted.

    All lengths in metres, masses in kg, angles in radians. Object dimensions are *full*
    extents (box: length, width, height; cylinder: diameter and length; sphere: diameter).

    Attributes
    ----------
    n_objects:
        Number of environment objects (8 in the paper).
    env_shapes:
        Shapes of environment objects, drawn with equal probability.
    spawn_low, spawn_high:
        Box of object spawn positions above the table (x, y, z), m.
    euler_range:
        Spawn Euler angles are uniform in [-euler_range, euler_range], rad.
    size_range:
        Each dimension of every primitive is uniform in this range, m.
    mass_range:
        Object mass, uniform, kg.
    friction_range:
        Sliding friction coefficient, uniform.
    held_shapes:
        Shapes of the grasped object, equal probability.
    grasp_radius:
        Radius of the cylinder (EE frame, about the EE z axis) that holds the grasped
        object's centre, m.
    grasp_z_range:
        Extent of that cylinder along the EE z axis, m.
    grasp_cone_aperture:
        Full aperture of the cone about the EE z axis in which the grasped object's z axis
        is drawn, rad (0.7 pi in the paper).
    table_half_size:
        Half extents of the table box, m; its top face is z = 0.
    table_center_xy:
        Table centre in the world frame, m.
    table_friction:
        Table sliding friction (not randomized in the paper).
    floor_height:
        Height of the floor's top face below the table top, m (catches objects that fall off).
    settle_time:
        Simulated seconds during which the objects settle before the episode starts.
    """

    n_objects: int = 8
    env_shapes: tuple[str, ...] = SHAPES_ENV
    spawn_low: tuple[float, float, float] = (0.2, -0.38, 0.1)
    spawn_high: tuple[float, float, float] = (0.8, 0.38, 0.4)
    euler_range: float = np.pi
    size_range: tuple[float, float] = (0.02, 0.3)
    mass_range: tuple[float, float] = (0.05, 2.0)
    friction_range: tuple[float, float] = (0.0, 1.0)
    held_shapes: tuple[str, ...] = SHAPES_HELD
    grasp_radius: float = 0.001
    grasp_z_range: tuple[float, float] = (-0.007, 0.001)
    grasp_cone_aperture: float = 0.7 * np.pi
    table_half_size: tuple[float, float, float] = (0.75, 0.9, 0.025)
    table_center_xy: tuple[float, float] = (0.45, 0.0)
    table_friction: float = 0.8
    floor_height: float = -0.75
    settle_time: float = 1.0

    def __post_init__(self) -> None:
        check_values(
            self,
            positive=("table_half_size", "table_friction"),
            at_least_zero=("friction_range", "grasp_radius", "settle_time"),
        )
        for name in ("size_range", "mass_range", "friction_range", "grasp_z_range"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"SceneConfig.{name} must be (low, high) with low <= high")
        if self.size_range[0] <= 0 or self.mass_range[0] <= 0:
            raise ValueError("SceneConfig sizes and masses must be positive")
        if self.n_objects < 0:
            raise ValueError("SceneConfig.n_objects must be >= 0")
        for shape in self.env_shapes:
            if shape not in SHAPES_HELD:
                raise ValueError(f"unknown environment object shape {shape!r}")
        for shape in self.held_shapes:
            if shape not in SHAPES_HELD:
                raise ValueError(f"unknown held object shape {shape!r}")


@dataclass
class ObjectSample:
    """One primitive object.

    ``size`` holds full extents: box (x, y, z); cylinder (diameter, length); sphere
    (diameter,). ``pos``/``quat`` are the spawn pose (world frame for environment objects,
    EE frame for the grasped object); ``quat`` is (w, x, y, z).
    """

    shape: str
    size: np.ndarray
    mass: float
    friction: float
    pos: np.ndarray
    quat: np.ndarray
    rgba: np.ndarray

    def mujoco_size(self) -> np.ndarray:
        """MuJoCo geom size (half extents / radius, half length)."""
        if self.shape == "box":
            return np.asarray(self.size) / 2.0
        if self.shape == "cylinder":
            return np.array([self.size[0] / 2.0, self.size[1] / 2.0, 0.0])
        return np.array([self.size[0] / 2.0, 0.0, 0.0])

    def half_extent_along(self, axis: np.ndarray) -> float:
        """Half of the object's extent along a unit ``axis`` given in its parent frame."""
        rot = Rotation.from_quat(self.quat, scalar_first=True).as_matrix()
        local = rot.T @ np.asarray(axis, dtype=float)
        if self.shape == "box":
            return float(np.abs(local) @ (np.asarray(self.size) / 2.0))
        if self.shape == "cylinder":
            radius, half_len = self.size[0] / 2.0, self.size[1] / 2.0
            along = abs(local[2])
            return float(radius * np.sqrt(max(0.0, 1.0 - along**2)) + half_len * along)
        return float(self.size[0] / 2.0)

    def as_dict(self) -> dict:
        return {
            "shape": self.shape,
            "size": np.asarray(self.size, dtype=float).tolist(),
            "mass": float(self.mass),
            "friction": float(self.friction),
            "pos": np.asarray(self.pos, dtype=float).tolist(),
            "quat": np.asarray(self.quat, dtype=float).tolist(),
        }


@dataclass
class SceneSample:
    """Everything random about one episode's scene."""

    objects: list[ObjectSample]
    held: ObjectSample
    extra: dict = field(default_factory=dict)


def _sample_primitive(
    shape: str, cfg: SceneConfig, rng: np.random.Generator
) -> tuple[np.ndarray, float, float]:
    n_dims = {"box": 3, "cylinder": 2, "sphere": 1}[shape]
    size = rng.uniform(*cfg.size_range, size=n_dims)
    mass = float(rng.uniform(*cfg.mass_range))
    friction = float(rng.uniform(*cfg.friction_range))
    return size, mass, friction


def _random_rgba(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.uniform(0.15, 0.95, size=3), [1.0]])


def sample_cone_quat(aperture: float, rng: np.random.Generator) -> np.ndarray:
    """Uniform orientation whose z axis lies in a cone of full ``aperture`` about +z.

    The z axis is uniform over the spherical cap, the spin about it uniform in [0, 2 pi).
    Returns (w, x, y, z).
    """
    cos_min = np.cos(aperture / 2.0)
    cos_t = rng.uniform(cos_min, 1.0)
    phi = rng.uniform(0.0, 2 * np.pi)
    spin = rng.uniform(0.0, 2 * np.pi)
    tilt = np.arccos(cos_t)
    axis = np.array([-np.sin(phi), np.cos(phi), 0.0])  # tilt axis in the xy plane
    rot = Rotation.from_rotvec(axis * tilt) * Rotation.from_rotvec([0.0, 0.0, spin])
    return rot.as_quat(scalar_first=True)


def sample_scene(cfg: SceneConfig, rng: np.random.Generator) -> SceneSample:
    """Draw the random part of a scene (Appendix A) from ``rng``."""
    objects = []
    low, high = np.asarray(cfg.spawn_low), np.asarray(cfg.spawn_high)
    for _ in range(cfg.n_objects):
        shape = cfg.env_shapes[rng.integers(len(cfg.env_shapes))]
        size, mass, friction = _sample_primitive(shape, cfg, rng)
        pos = rng.uniform(low, high)
        euler = rng.uniform(-cfg.euler_range, cfg.euler_range, size=3)
        quat = Rotation.from_euler("xyz", euler).as_quat(scalar_first=True)
        objects.append(ObjectSample(shape, size, mass, friction, pos, quat, _random_rgba(rng)))

    shape = cfg.held_shapes[rng.integers(len(cfg.held_shapes))]
    size, mass, friction = _sample_primitive(shape, cfg, rng)
    radius = cfg.grasp_radius * np.sqrt(rng.uniform())
    angle = rng.uniform(0.0, 2 * np.pi)
    pos = np.array(
        [radius * np.cos(angle), radius * np.sin(angle), rng.uniform(*cfg.grasp_z_range)]
    )
    quat = sample_cone_quat(cfg.grasp_cone_aperture, rng)
    held = ObjectSample(shape, size, mass, friction, pos, quat, _random_rgba(rng))
    return SceneSample(objects=objects, held=held)


_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
}


def _set_geom(geom: mujoco.MjsGeom, obj: ObjectSample) -> None:
    geom.type = _GEOM_TYPES[obj.shape]
    geom.size = obj.mujoco_size()
    geom.mass = obj.mass
    geom.friction = [obj.friction, 0.005, 0.0001]
    geom.rgba = obj.rgba


@dataclass(frozen=True)
class SceneInfo:
    """Names and ids in a compiled scene that the environment needs."""

    held_body: int
    held_geom: int
    table_geom: int
    floor_geom: int
    object_bodies: np.ndarray
    target_mocap: int
    camera: int


def ee_pose_in_hand(robot_model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Pose (pos, quat) of the EE site in the hand body frame."""
    site = robot_model.site(robot.EE_SITE)
    return site.pos.copy(), site.quat.copy()


def compose(
    pos_a: np.ndarray, quat_a: np.ndarray, pos_b: np.ndarray, quat_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pose a * b of (pos, quat) pairs."""
    pos, quat = np.zeros(3), np.zeros(4)
    mujoco.mju_mulPose(pos, quat, pos_a, quat_a, pos_b, quat_b)
    return pos, quat


def add_table(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    """Table (top face at z = 0) and a floor below it."""
    half = np.asarray(cfg.table_half_size)
    spec.worldbody.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=half,
        pos=[cfg.table_center_xy[0], cfg.table_center_xy[1], -half[2]],
        rgba=[0.55, 0.45, 0.35, 1.0],
        friction=[cfg.table_friction, 0.005, 0.0001],
        contype=robot.WORLD_CONTYPE,
        conaffinity=robot.WORLD_CONAFFINITY,
        group=robot.GROUP_TABLE,
    )
    # A box, not a plane: a CPU rasterizer spends ~1.4 ms a frame on a plane's grid of
    # quads, and a plane is a narrow-phase candidate of every geom each physics step.
    spec.worldbody.add_geom(
        name=FLOOR_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[4.0, 4.0, FLOOR_HALF_THICKNESS],
        pos=[0.0, 0.0, cfg.floor_height - FLOOR_HALF_THICKNESS],
        rgba=[0.3, 0.3, 0.32, 1.0],
        contype=robot.WORLD_CONTYPE,
        conaffinity=robot.WORLD_CONAFFINITY,
        group=robot.GROUP_TABLE,
    )
    spec.worldbody.add_light(pos=[0.5, 0.0, 2.0], dir=[0.0, 0.0, -1.0], castshadow=False)


def add_impedance_target(spec: mujoco.MjSpec) -> None:
    """Mocap body whose site is the reference of the Cartesian impedance actuators."""
    body = spec.worldbody.add_body(name=TARGET_BODY, mocap=True, pos=[0.5, 0.0, 0.3])
    body.add_site(name=TARGET_SITE, size=[0.005, 0.005, 0.005], group=5, rgba=[0, 1, 0, 0.3])


def build_base_spec(
    scene_cfg: SceneConfig,
    camera_cfg: CameraConfig,
    robot_cfg: robot.RobotConfig | None = None,
) -> mujoco.MjSpec:
    """Robot, table, floor, camera and impedance target: everything not randomized."""
    spec = robot.load_panda_spec(robot_cfg)
    spec.visual.global_.offwidth = max(640, camera_cfg.width)
    spec.visual.global_.offheight = max(480, camera_cfg.height)
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = camera_cfg.msaa_samples
    spec.visual.quality.numstacks = camera_cfg.curve_stacks
    spec.visual.map.znear = 0.01
    spec.visual.map.zfar = 50.0
    add_table(spec, scene_cfg)
    add_camera(spec, camera_cfg)
    add_impedance_target(spec)
    return spec


def add_objects(
    spec: mujoco.MjSpec,
    sample: SceneSample,
    ee_in_hand: tuple[np.ndarray, np.ndarray],
    compensate_payload: bool,
) -> None:
    """Add the environment objects (free bodies) and the rigidly held object to ``spec``."""
    for i, obj in enumerate(sample.objects):
        body = spec.worldbody.add_body(name=f"object_{i}", pos=obj.pos, quat=obj.quat)
        body.add_freejoint(name=f"object_{i}_joint")
        geom = body.add_geom(
            name=f"object_{i}_geom",
            contype=robot.WORLD_CONTYPE,
            conaffinity=robot.WORLD_CONAFFINITY,
            group=robot.GROUP_OBJECTS,
        )
        _set_geom(geom, obj)

    hand = spec.body(robot.HAND_BODY)
    pos, quat = compose(*ee_in_hand, sample.held.pos, sample.held.quat)
    held = hand.add_body(name=HELD_BODY, pos=pos, quat=quat)
    held.gravcomp = 1.0 if compensate_payload else 0.0
    geom = held.add_geom(
        name=HELD_GEOM,
        contype=robot.HELD_CONTYPE,
        conaffinity=robot.HELD_CONAFFINITY,
        group=robot.GROUP_HELD,
    )
    _set_geom(geom, sample.held)


def scene_info(model: mujoco.MjModel, n_objects: int, camera_name: str) -> SceneInfo:
    return SceneInfo(
        held_body=model.body(HELD_BODY).id,
        held_geom=model.geom(HELD_GEOM).id,
        table_geom=model.geom(TABLE_GEOM).id,
        floor_geom=model.geom(FLOOR_GEOM).id,
        object_bodies=np.array([model.body(f"object_{i}").id for i in range(n_objects)], int),
        target_mocap=int(model.body(TARGET_BODY).mocapid[0]),
        camera=model.camera(camera_name).id,
    )
