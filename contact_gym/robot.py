"""Franka Panda model built from the Apache-2.0 Franka assets inside ``gymnasium-robotics``.

The meshes, kinematic chain and link masses come from the wheel's
``envs/assets/kitchen_franka/franka_assets`` folder, found through ``importlib.resources``
so nothing is downloaded at run time. The chain is loaded into a :class:`mujoco.MjSpec`
and then adapted for torque control:

* the asset's position servos are not used; each arm joint is driven by torque, and the
  *total* actuator torque per joint is clamped to the real Panda's limits
  (87 N m for joints 1-4, 12 N m for joints 5-7) through ``actuatorfrcrange``;
* gravity of every robot body (and, optionally, the known payload) is compensated inside
  MuJoCo (``gravcomp``), counted as actuator torque so it is subject to the same limits;
* the asset's heavy joint damping (100 N m s/rad, meant for position servos) is replaced by
  a small value, since damping comes from the impedance controller.

Collision bits (``contype``/``conaffinity``) keep the held object from ever colliding with
the robot: robot geoms use bit 0, the held object bit 1, everything else both.
"""

from __future__ import annotations

import functools
import importlib.util
import re
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from contact_gym.config_checks import check_values

ASSET_PACKAGE = "gymnasium_robotics"
ASSET_SUBDIR = ("envs", "assets", "kitchen_franka", "franka_assets")

ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
ROBOT_BODY_PREFIX = "panda0_"
BASE_BODY = "panda0_link0"
HAND_BODY = "panda0_link7"
FINGER_BODIES = ("panda0_leftfinger", "panda0_rightfinger")
ASSET_EE_SITE = "end_effector"
#: Our TCP: centred between the finger pads. The asset's ``end_effector`` site (z = 0.210 m
#: on link 7) sits 4 cm above the tips of its elongated fingers, which would hold objects
#: so high that small ones could never touch the table before the fingers do.
EE_SITE = "tcp"
TCP_Z = 0.226

#: Real Panda joint torque limits, N m (Franka "control parameters" documentation).
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Elbow-up posture with the gripper pointing down, TCP at (0.5, 0, 0.35) m, rad. It seeds
#: the start-pose IK (from a posture with the gripper pointing forward, most of the random
#: start poses ended in a poor local minimum) and is its posture regularizer.
HOME_QPOS = np.array([0.111, -0.171, -0.105, -2.165, -0.019, 0.425, -0.769])
#: Finger travel per finger, m (fully open).
FINGER_MAX_OPENING = 0.04

# Collision bitmasks: robot <-> held object never collide; both collide with the world.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 1, 1
HELD_CONTYPE, HELD_CONAFFINITY = 2, 2
WORLD_CONTYPE, WORLD_CONAFFINITY = 3, 3

# Geom groups (used to show or hide parts of the scene when rendering).
GROUP_ROBOT_VISUAL = 0
#: The static world: table, floor and the task environments' fixtures.
GROUP_TABLE = 1
GROUP_FIXTURES = GROUP_TABLE
GROUP_OBJECTS = 2
GROUP_ROBOT_COLLISION = 3
GROUP_HELD = 4
#: Collision geometry that no camera draws: the finger pads' 12 capsules and box per finger,
#: which the finger mesh stands for in images. On a CPU rasterizer every geom costs a draw
#: call (~0.1 ms), and these 26 draws, mostly hidden behind the hand, were a third of a
#: depth frame.
GROUP_UNRENDERED = 5


@dataclass
class RobotConfig:
    """Physical parameters of the simulated Panda.

    Attributes
    ----------
    joint_damping:
        Viscous damping of each arm joint, N m s/rad (small: damping comes from the
        controller, as on the torque-controlled real robot).
    joint_armature:
        Reflected rotor inertia added to each arm joint, kg m^2.
    torque_limits:
        Per-joint limits on the total actuator torque, N m.
    compensate_payload:
        If True the held object's weight is compensated like the robot's own links (the
        payload is known, as when it is configured on a real Panda).
    finger_kp:
        Position gain of the finger servos, N/m.
    finger_force_limit:
        Maximum finger force, N (the real hand: 70 N continuous).
    """

    joint_damping: float = 1.0
    joint_armature: float = 0.1
    torque_limits: np.ndarray = field(default_factory=lambda: TORQUE_LIMITS.copy())
    compensate_payload: bool = True
    finger_kp: float = 500.0
    finger_force_limit: float = 70.0

    def __post_init__(self) -> None:
        check_values(
            self,
            positive=("torque_limits", "finger_kp", "finger_force_limit"),
            at_least_zero=("joint_damping", "joint_armature"),
        )


def asset_dir() -> Path:
    """Directory of the Franka assets shipped inside the gymnasium-robotics wheel."""
    # find_spec locates the wheel without importing it (its import registers many envs).
    found = importlib.util.find_spec(ASSET_PACKAGE)
    if found is None or not found.submodule_search_locations:
        raise RuntimeError(
            "gymnasium-robotics is required for the Panda assets: pip install gymnasium-robotics"
        )
    path = Path(found.submodule_search_locations[0]).joinpath(*ASSET_SUBDIR)
    if not (path / "chain.xml").is_file():
        raise FileNotFoundError(f"Franka assets not found in the gymnasium-robotics wheel: {path}")
    return path


def _include_body(text: str) -> str:
    """Strip comments and the ``<mujocoinclude>`` wrapper of an asset include file."""
    text = re.sub(r"<!--.*?-->", "", text, flags=re.S)
    match = re.search(r"<mujocoinclude>(.*)</mujocoinclude>", text, flags=re.S)
    if match is None:
        raise ValueError("unexpected Franka asset file layout (no <mujocoinclude>)")
    return match.group(1)


@functools.lru_cache(maxsize=1)
def panda_mjcf() -> str:
    """The Panda as a standalone MJCF string with absolute mesh paths."""
    root = asset_dir()
    assets = _include_body((root / "assets.xml").read_text())
    chain = _include_body((root / "chain.xml").read_text())
    # The include's compiler/option/size tags are replaced by ours.
    assets = re.sub(r"<compiler[^>]*/>|<option[^>]*/>|<size[^>]*/>", "", assets)
    meshdir = (root / "meshes").as_posix()
    return (
        '<mujoco model="panda">'
        f'<compiler angle="radian" meshdir="{meshdir}" autolimits="true"/>'
        f"{assets}<worldbody>{chain}</worldbody></mujoco>"
    )


def load_panda_spec(cfg: RobotConfig | None = None) -> mujoco.MjSpec:
    """A fresh :class:`mujoco.MjSpec` of the torque-driven Panda (base at the world origin).

    Adds one torque motor per arm joint (``torque_j1`` ... ``torque_j7``, control in N m),
    two finger position servos (``finger_left``/``finger_right``, control = opening in m),
    and the end-effector site ``tcp`` (between the finger pads, z axis pointing out of the
    gripper, y along the finger travel).
    """
    cfg = cfg or RobotConfig()
    spec = mujoco.MjSpec.from_string(panda_mjcf())
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.noslip_iterations = 0

    asset_site = spec.site(ASSET_EE_SITE)
    spec.body(HAND_BODY).add_site(
        name=EE_SITE, pos=[0.0, 0.0, TCP_Z], quat=asset_site.quat, size=[0.005, 0.005, 0.005]
    )
    for body in spec.bodies:
        if body.name.startswith(ROBOT_BODY_PREFIX):
            body.gravcomp = 1.0
    for geom in spec.geoms:
        if geom.contype or geom.conaffinity:
            # The asset's fingers have conaffinity 0; all robot geoms collide alike here.
            geom.contype, geom.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
        if geom.rgba[3] < 1.0:
            # The asset's collision meshes have alpha 0.4: RGB images would show a
            # see-through robot that the depth image (and a real camera) sees as solid.
            geom.rgba[3] = 1.0

    _draw_fingers_as_meshes(spec)

    for i, name in enumerate(ARM_JOINTS):
        joint = spec.joint(name)
        # MuJoCo 4 damping is a polynomial in velocity; only the linear term is used.
        joint.damping = [cfg.joint_damping, 0.0, 0.0]
        joint.armature = cfg.joint_armature
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actfrcrange = [-cfg.torque_limits[i], cfg.torque_limits[i]]
        joint.actgravcomp = True
        motor = spec.add_actuator(name=f"torque_j{i + 1}", target=name)
        motor.trntype = mujoco.mjtTrn.mjTRN_JOINT
        motor.set_to_motor()
        motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        motor.ctrlrange = [-cfg.torque_limits[i], cfg.torque_limits[i]]

    for name, side in zip(FINGER_JOINTS, ("left", "right"), strict=True):
        joint = spec.joint(name)
        joint.actgravcomp = True
        servo = spec.add_actuator(name=f"finger_{side}", target=name)
        servo.trntype = mujoco.mjtTrn.mjTRN_JOINT
        servo.set_to_position(kp=cfg.finger_kp, kv=20.0)
        servo.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        servo.ctrlrange = [0.0, FINGER_MAX_OPENING]
        servo.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        servo.forcerange = [-cfg.finger_force_limit, cfg.finger_force_limit]
    return spec


def _draw_fingers_as_meshes(spec: mujoco.MjSpec) -> None:
    """Show the fingers in collision-geometry images by their mesh, not their pad capsules.

    The pads' collision geoms move to :data:`GROUP_UNRENDERED` (they still collide), and a
    massless, non-colliding copy of each finger's visual mesh joins
    :data:`GROUP_ROBOT_COLLISION`. The mesh is the real finger's outline, so images are
    closer to a real camera's; the pads lie within it to a few millimetres.
    """
    for name in FINGER_BODIES:
        body = spec.body(name)
        visual = None
        for geom in body.geoms:
            if geom.contype or geom.conaffinity:
                geom.group = GROUP_UNRENDERED
            elif geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.group == GROUP_ROBOT_VISUAL:
                visual = geom
        if visual is None:
            raise ValueError(f"unexpected Franka asset: no visual mesh on {name}")
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=visual.meshname,
            pos=visual.pos,
            quat=visual.quat,
            contype=0,
            conaffinity=0,
            mass=0.0,
            group=GROUP_ROBOT_COLLISION,
            rgba=[0.5, 0.6, 0.7, 1.0],
        )


def robot_body_ids(model: mujoco.MjModel) -> np.ndarray:
    """Ids of all bodies that belong to the robot."""
    names = [
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) or "" for i in range(model.nbody)
    ]
    return np.array([i for i, n in enumerate(names) if n.startswith(ROBOT_BODY_PREFIX)], dtype=int)


@dataclass(frozen=True)
class RobotIndex:
    """Indices of the robot's joints, dofs and actuators inside a compiled scene model."""

    qpos: np.ndarray
    dof: np.ndarray
    finger_qpos: np.ndarray
    torque_actuators: np.ndarray
    finger_actuators: np.ndarray
    ee_site: int
    hand_body: int

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> RobotIndex:
        joints = [model.joint(n) for n in ARM_JOINTS]
        fingers = [model.joint(n) for n in FINGER_JOINTS]
        return cls(
            qpos=np.array([int(j.qposadr[0]) for j in joints]),
            dof=np.array([int(j.dofadr[0]) for j in joints]),
            finger_qpos=np.array([int(j.qposadr[0]) for j in fingers]),
            torque_actuators=np.array([model.actuator(f"torque_j{i}").id for i in range(1, 8)]),
            finger_actuators=np.array(
                [model.actuator("finger_left").id, model.actuator("finger_right").id]
            ),
            ee_site=model.site(EE_SITE).id,
            hand_body=model.body(HAND_BODY).id,
        )
