"""The Franka Panda arm with its parallel gripper, from gymnasium-robotics' kitchen assets.

The MJCF fragments (``chain.xml``, ``assets.xml``, ``actuator.xml`` in
``gymnasium_robotics/envs/assets/kitchen_franka/franka_assets/``) are read from the installed
package and edited with :class:`mujoco.MjSpec`; nothing is copied into this repository. Edits:

- the gripper's stroke is cut from the Panda's 80 mm to the paper's 68 mm (Schunk PG 70, sec.
  2.1): each finger slides 0..34 mm;
- the two fingers are coupled by a joint equality (as the Panda's fingers are mechanically) and
  driven by one position actuator whose ``ctrl`` is the target of one finger (m), i.e. half the
  opening;
- gravity compensation on every link (``gravcomp=1``): Franka's joint controller compensates
  gravity, so a position target is held without a gravity sag;
- visual geoms move to group 2 (the scene's groups 0-1 are what the depth scanner sees);
- a ``tool`` site (the tool centre point) between the finger pads.

The arm's gains and torque limits are the asset's, which follow Franka's published limits:
position servos kp = 870 N m/rad on joints 1-4 (torque limit 87 N m) and 120 N m/rad on joints 5-7
(12 N m), joint damping 100 / 10 N m s/rad.

The gripper is modelled as the Franka Hand's force-limited grasp: a stiff, critically damped
finger servo (``GRIPPER_KP``, 20000 N/m) whose target the env moves at most ``FINGER_SPEED``
(0.05 m/s per finger: 0.1 m/s between the jaws, the gripper's top speed in frankx), so the
jaws close at that speed and, once they meet the object, squeeze it with a force that rises
within about 0.15 s to the env's ``grasp_force`` (default ``GRASP_FORCE``, 70 N, the Hand's
continuous grasp force). The asset's own servo (kp = 500 N/m on each finger, its 70 N limit
never reached) squeezed a 46 mm object with about 6 N per jaw once the fingers were coupled,
and a 0.55 kg bottle slid out of the closed jaws when the person let go (the main failure of
the handover benchmark's Table 1 until Dec 24). The one actuator drives finger 1 and finger 2
follows through the coupling, so each jaw presses with half the actuator's force: its force
limit is twice the grasp force.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from kopt_gym.errors import InvalidArgumentError
from kopt_gym.paths import gymnasium_robotics_assets

__all__ = [
    "ARM_JOINTS",
    "FINGER_JOINTS",
    "ARM_BODIES",
    "FINGER_BODIES",
    "BASE_BODY",
    "TOOL_SITE",
    "GRIPPER_ACTUATOR",
    "MAX_OPENING",
    "GRASP_FORCE",
    "MAX_GRASP_FORCE",
    "FINGER_SPEED",
    "GRIPPER_KP",
    "GRIPPER_KV",
    "HOME_QPOS",
    "MAX_JOINT_SPEED",
    "sustained_joint_speed",
    "franka_assets_dir",
    "panda_spec",
    "panda_model",
]

_FRAGMENTS = ("assets.xml", "chain.xml", "actuator.xml")
# Names in the asset (the kitchen's "robot:" joint prefix is part of the asset's names).
ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
BASE_BODY = "panda0_link0"
ARM_BODIES = tuple(f"panda0_link{i}" for i in range(1, 8))
FINGER_BODIES = ("panda0_leftfinger", "panda0_rightfinger")
TOOL_SITE = "tool"
GRIPPER_ACTUATOR = "gripper"
MAX_OPENING = 0.068  # m, full stroke (the paper's Schunk PG 70); each finger moves half of it
GRASP_FORCE = 70.0  # N each jaw presses with (the Franka Hand's continuous grasp force)
MAX_GRASP_FORCE = 140.0  # N, the Franka Hand's maximum grasp force
FINGER_SPEED = 0.05  # m/s per finger (0.1 m/s between the jaws, the Hand's top speed)
GRIPPER_KP = 20000.0  # N/m, finger servo gain: the full grasp force 7 mm past the contact
# N s/m, its velocity gain: with the joints' own 2 x 100 N s/m, critical for the two fingers'
# 2 x 5 kg armature (2 sqrt(kp m) = 894), so the jaws follow the moving target without overshoot
GRIPPER_KV = 700.0
# Tool centre point: the middle of the finger pads, on link7's z axis (m). The fingers' bodies
# sit at 0.1654 m; their pad capsules span 0.035-0.0875 m of the finger frame.
_TOOL_Z = 0.1654 + 0.06
# Franka's joint velocity limits (rad/s), datasheet.
MAX_JOINT_SPEED = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
# A "ready" posture: the tool 0.46 m in front of the base and 0.46 m above it, pointing down.
HOME_QPOS = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 0.1, 0.785])


def sustained_joint_speed(model: mujoco.MjModel) -> np.ndarray:
    """``(7,)`` rad/s: per arm joint of ``model`` (the arm alone or a scene holding it), the
    speed at which its servo's torque limit balances the joint's damping, the fastest the
    simulated arm keeps up: 87 N m / 100 N m s/rad = 0.87 rad/s on joints 1-4 and 12 / 10 =
    1.2 rad/s on joints 5-7, against the datasheet's :data:`MAX_JOINT_SPEED` (2.175 / 2.61),
    which the env's joint targets may move at. A target moving faster runs ahead of the arm
    (traced on a Table 1 approach: joint 4 0.25 rad behind its target at 0.84 rad/s)."""
    joint_type = mujoco.mjtObj.mjOBJ_JOINT
    names = [mujoco.mj_id2name(model, joint_type, j) or "" for j in range(model.njnt)]
    speeds = np.full(len(ARM_JOINTS), np.inf)
    for i, joint in enumerate(ARM_JOINTS):
        found = [j for j, name in enumerate(names) if name.endswith(joint)]
        if len(found) != 1:
            raise InvalidArgumentError(
                f"the model has {len(found)} joints named *{joint}; pass the arm's model or a "
                "scene holding one Panda"
            )
        jid = found[0]
        driving = np.flatnonzero((model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT)
                                 & (model.actuator_trnid[:, 0] == jid))  # fmt: skip
        torque = np.inf
        for a in driving:
            if model.actuator_forcelimited[a]:
                torque = min(torque, float(np.abs(model.actuator_forcerange[a]).max()))
        if model.jnt_actfrclimited[jid]:
            torque = min(torque, float(np.abs(model.jnt_actfrcrange[jid]).max()))
        damping = float(model.dof_damping[model.jnt_dofadr[jid]])
        if damping > 0 and math.isfinite(torque):
            speeds[i] = torque / damping
    return speeds


def franka_assets_dir() -> Path:
    """``gymnasium_robotics/envs/assets/kitchen_franka/franka_assets`` of the installed package."""
    root = gymnasium_robotics_assets("kitchen_franka", used_by="Handover-v0 (the Franka Panda)")
    root = root / "franka_assets"
    missing = [name for name in _FRAGMENTS if not (root / name).is_file()]
    if missing:
        raise InvalidArgumentError(
            f"gymnasium-robotics at {root.parent} lacks the Franka assets {missing}; install "
            "gymnasium-robotics>=1.4"
        )
    return root


def panda_spec() -> mujoco.MjSpec:
    """The edited Panda (see the module docstring) as an MjSpec with base body ``panda0_link0``
    at the origin; attach it into a scene with ``scene.attach(panda_spec(), site=...)``."""
    root = franka_assets_dir()
    # The asset's assets.xml sets meshdir relative to the kitchen scene; the later compiler
    # element points it at the installed mesh folder instead.
    xml = f"""<mujoco model="panda">
  <include file="assets.xml"/>
  <compiler meshdir="{root / "meshes"}"/>
  <worldbody><include file="chain.xml"/></worldbody>
  <include file="actuator.xml"/>
</mujoco>"""
    spec = mujoco.MjSpec.from_string(xml, include={n: (root / n).read_bytes() for n in _FRAGMENTS})
    spec.nuser_actuator = -1
    for actuator in spec.actuators:
        actuator.userdata = []
    for name in (BASE_BODY, *ARM_BODIES, *FINGER_BODIES):
        spec.body(name).gravcomp = 1.0
    for geom in spec.geoms:
        if geom.contype == 0 and geom.conaffinity == 0:  # visual meshes
            geom.group = 2
    half = MAX_OPENING / 2
    for name in FINGER_JOINTS:
        spec.joint(name).range = [0.0, half]
    # One gripper actuator on finger 1; finger 2 follows through the equality.
    spec.delete(spec.actuator("l_gripper_finger_joint"))
    gripper = spec.actuator("r_gripper_finger_joint")
    gripper.name = GRIPPER_ACTUATOR
    gripper.ctrlrange = [0.0, half]
    gripper.gainprm[0] = GRIPPER_KP
    gripper.biasprm[1] = -GRIPPER_KP
    gripper.biasprm[2] = -GRIPPER_KV
    gripper.forcerange = [-2.0 * GRASP_FORCE, 2.0 * GRASP_FORCE]  # each jaw presses with half
    spec.add_equality(
        type=mujoco.mjtEq.mjEQ_JOINT,
        name="finger_coupling",
        name1=FINGER_JOINTS[1],
        name2=FINGER_JOINTS[0],
        data=[0.0, 1.0, 0.0, 0.0, 0.0] + [0.0] * 7,
    )
    # Tool frame: z along the fingers (approach), y along finger 1's slide axis (the jaw axis).
    spec.body("panda0_link7").add_site(
        name=TOOL_SITE,
        pos=[0.0, 0.0, _TOOL_Z],
        quat=[0.92387953, 0.0, 0.0, -0.38268343],
        size=[0.005, 0.005, 0.005],
        group=4,
    )
    return spec


def panda_model() -> mujoco.MjModel:
    """The arm alone on the floor (base at the origin), e.g. for Jacobian IK (mink)."""
    return panda_spec().compile()
