"""Our Franka Emika Panda, built with ``mujoco.MjSpec`` from published numbers.

Every number below is restated from public sources (the Franka docs' kinematic
chain, Gaz et al. 2019's identified inertial and friction parameters, Franka's
joint limits); no model file is copied. Collision and visual geometry are
primitives (capsules) of roughly the real links' size.

Frames follow the Franka convention: ``link0`` is the base, every joint turns
about its child's local +z, and the flange sits 0.107 m along ``link7``'s z.
"""

from __future__ import annotations

import mujoco
import numpy as np

from tmskills.limits import PHYSICS_TICK_S

JOINT_NAMES = tuple(f"joint{i}" for i in range(1, 8))

# Child-in-parent offsets (pos m, quat w x y z) of link1..link7 (Franka docs, Craig DH).
_S = np.sqrt(0.5)
LINK_OFFSETS = (
    ((0, 0, 0.333), (1, 0, 0, 0)),
    ((0, 0, 0), (_S, -_S, 0, 0)),
    ((0, -0.316, 0), (_S, _S, 0, 0)),
    ((0.0825, 0, 0), (_S, _S, 0, 0)),
    ((-0.0825, 0.384, 0), (_S, -_S, 0, 0)),
    ((0, 0, 0), (_S, _S, 0, 0)),
    ((0.088, 0, 0), (_S, _S, 0, 0)),
)
FLANGE_OFFSET_M = 0.107

# Gaz et al. 2019 identified feasible parameters: mass kg, COM m, inertia about COM
# (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) kg m^2 -- MuJoCo's `fullinertia` order.
LINK_INERTIALS = (
    (4.970684, (0.003875, 0.002081, -0.04762), (0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169)),
    (0.646926, (-0.003141, -0.02872, 0.003495), (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704)),
    (3.228604, (0.027518, 0.039252, -0.066502), (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805)),
    (3.587895, (-0.05317, 0.104419, 0.027454), (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641)),
    (1.225946, (-0.011953, 0.041065, -0.038437), (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229)),
    (1.666555, (0.060149, -0.014117, -0.010517), (0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341)),
    (0.735522, (0.010517, -0.004252, 0.061597), (0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741)),
)
LINK0_INERTIAL = (
    0.629769,
    (-0.041018, -0.00014, 0.049974),
    (0.00315, 0.00388, 0.004285, 8.2904e-7, 0.00015, 8.2299e-6),
)

Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
DQ_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
CARTESIAN_SPEED_MAX_M_S = 1.7
CARTESIAN_ROT_SPEED_MAX_RAD_S = 2.5
SHOULDER_M = np.array([0.0, 0.0, 0.333])  # joint 2's axis: the centre of the Panda's reach
REACH_M = 0.85  # the Panda's reach (0.855 m) from the shoulder
MIN_Z_M = 0.05  # keep the pad above the robot's own base plate

# Joint friction, Gaz et al. 2019 one-step identification (linear model):
# viscous f_v (N m s/rad) as MuJoCo `damping`, Coulomb f_c (N m) as `frictionloss`.
# This is real robot physics the expert's estimate does not see (shared notes:
# the likeliest reason the paper's expert is far off).
JOINT_VISCOUS = np.array([0.0628, 0.2088, 0.0361, 0.2174, 0.1021, 1.6128e-4, 0.0632])
JOINT_COULOMB = np.array([0.2549, 0.1413, 0.1879, 0.3625, 0.2728, 0.1529, 0.2097])
ARMATURE = 0.1  # kg m^2, rotor inertia as in common Panda models

# MuJoCo Menagerie's "home": flange above the table, tool axis pointing down.
HOME_Q = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])

# Capsules (fromto in link frame, radius m): coarse link shapes for looks and collision.
_LINK_CAPSULES = (
    (((0, 0, -0.19), (0, 0, -0.05)), 0.06),
    (((0, 0, 0), (0, -0.2, 0)), 0.06),
    (((0, 0, -0.12), (0, 0, 0)), 0.06),
    (((0, 0, 0), (-0.08, 0.12, 0)), 0.06),
    (((0, 0, -0.24), (0, 0, -0.06)), 0.05),
    (((0, 0, -0.02), (0.088, 0, 0)), 0.045),
    (((0, 0, 0), (0, 0, 0.08)), 0.04),
)

ARM_CONTYPE = 2  # arm links touch the world but never each other


def add_panda(parent: mujoco.MjsBody) -> mujoco.MjsBody:
    """Add link0..link7 with joints and motors to ``parent``; return the flange body (link7).

    The caller attaches the tool to the returned body at z = ``FLANGE_OFFSET_M``.
    """
    base = parent.add_body(name="link0")
    _set_inertial(base, LINK0_INERTIAL)
    base.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=(0.07, 0.07, 0),
        pos=(0, 0, 0.07),
        rgba=(0.9, 0.9, 0.9, 1),
        contype=0,
        conaffinity=0,
    )
    body = base
    for i, ((pos, quat), inertial, (fromto, radius)) in enumerate(zip(LINK_OFFSETS, LINK_INERTIALS, _LINK_CAPSULES)):
        body = body.add_body(name=f"link{i + 1}", pos=pos, quat=quat)
        _set_inertial(body, inertial)
        body.add_joint(
            name=JOINT_NAMES[i],
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=(0, 0, 1),
            range=(Q_MIN[i], Q_MAX[i]),
            armature=ARMATURE,
            damping=JOINT_VISCOUS[i],
            frictionloss=JOINT_COULOMB[i],
        )
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=(*fromto[0], *fromto[1]),
            size=(radius, 0, 0),
            rgba=(0.95, 0.95, 0.95, 1),
            contype=ARM_CONTYPE,
            conaffinity=0,
        )
    return body


def add_motors(spec: mujoco.MjSpec) -> None:
    """One torque motor per joint, clipped at the Panda's rated torques."""
    for name, tau in zip(JOINT_NAMES, TAU_MAX):
        act = spec.add_actuator(name=f"motor_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.ctrllimited = True
        act.ctrlrange = (-tau, tau)


def _set_inertial(body: mujoco.MjsBody, inertial) -> None:
    mass, com, full = inertial
    body.mass = mass
    body.ipos = com
    body.fullinertia = full
    body.explicitinertial = True


def base_spec() -> mujoco.MjSpec:
    """An empty spec with the physics options every tmskills scene shares."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    spec.option.timestep = PHYSICS_TICK_S  # 1 kHz, the Panda's torque-control rate
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    return spec


def bare_arm_model() -> mujoco.MjModel:
    """The arm alone (no tool), mounted at the world origin."""
    spec = base_spec()
    flange = add_panda(spec.worldbody)
    flange.add_site(name="flange", pos=(0, 0, FLANGE_OFFSET_M))
    add_motors(spec)
    return spec.compile()


def arm_dynamics(q, with_tool: bool = False) -> dict:
    """Flange pose, gravity torque and mass matrix of our model at joint angles ``q``.

    With ``with_tool`` the wiping tool (and its F/T sensor) hangs on the flange,
    as in the wiping cell. Values are in the robot base frame, SI units, so they
    compare directly with published Panda numbers.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q must be 7 finite joint angles, got shape {q.shape}")
    if with_tool:
        from tmskills.cell.tool import add_tool  # local import: the tool builds on the robot

        spec = base_spec()
        flange = add_panda(spec.worldbody)
        flange.add_site(name="flange", pos=(0, 0, FLANGE_OFFSET_M))
        add_tool(flange)
        add_motors(spec)
        model = spec.compile()
    else:
        model = bare_arm_model()
    data = mujoco.MjData(model)
    arm_dofs = [model.jnt_dofadr[model.joint(n).id] for n in JOINT_NAMES]
    data.qpos[[model.jnt_qposadr[model.joint(n).id] for n in JOINT_NAMES]] = q
    mujoco.mj_forward(model, data)
    site = model.site("flange").id
    full_m = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full_m)
    return {
        "flange_pos": data.site_xpos[site].copy(),
        "flange_rot": data.site_xmat[site].reshape(3, 3).copy(),
        "gravity_torque": data.qfrc_bias[arm_dofs].copy(),  # q_dot = 0: bias is gravity only
        "mass_matrix": full_m[np.ix_(arm_dofs, arm_dofs)],
    }
