"""The wiping tool: a 6-axis F/T sensor on the flange, a rigid holder and a compliant felt pad.

Why the pad is its own body on a spring: a rigid pad sliding on a rigid surface at
mu = 0.5 chatters (in contact only 26-40 % of the time in the prototype, whatever the
solver settings). A ~50 g pad on a short slide joint along the tool axis, like a
sprung polishing head, keeps sliding contact steady (98-99 % in contact) because the
spring, not the stiff contact constraint, carries the normal-force fluctuations.
"""

from __future__ import annotations

import mujoco

# Geometry along the tool axis (flange z), m. The pad face sits where the Franka
# hand's TCP would be: 0.107 + 0.1034 = 0.2104 m from link7.
PAD_FACE_FROM_FLANGE_M = 0.1034
PAD_RADIUS_M = 0.02  # a felt disc of 40 mm diameter
PAD_HALF_THICKNESS_M = 0.005
PAD_MASS_KG = 0.05

# The sprung pad: 2000 N/m compresses 2.5 mm at 5 N; 20 N s/m damps it near critically
# for its 50 g (zeta ~ 1); +-10 mm travel, like a compliant polishing head.
PAD_SPRING_N_M = 2000.0
PAD_DAMPING_N_S_M = 20.0
PAD_TRAVEL_M = 0.01

# The holder weighs what the Franka hand weighs (0.73 kg, COM 3 cm along the axis).
HOLDER_MASS_KG = 0.73
HOLDER_COM_M = (0.0, 0.0, 0.03)
TOOL_MASS_KG = HOLDER_MASS_KG + PAD_MASS_KG

# Soft contact of the felt: a 20 ms time constant, critically damped (solref). Four-dimensional
# contact adds torsional friction so the disc cannot spin freely on the surface.
PAD_SOLREF = (0.02, 1.0)
PAD_CONDIM = 4
PAD_CONTYPE = 1
# The felt's impedance (solimp: d from 0.7 at first touch to 0.9 at 1 mm). With MuJoCo's
# default (0.9 -> 0.95) the pad carried 5 N at 0.09 mm of penetration, and sliding friction
# (the elliptic cone couples it to the normal force) pushed it out to 0.008 mm, then past 0:
# the contact vanished for single ticks, every ~60 ms on the box at 5 cm/s and mu 0.4, more
# the faster and the higher mu. At 0.7 -> 0.9 it sits 0.5 mm deep and slides at 0.47 mm:
# no dropout from mu 0.3 to 0.5 and 2 to 8 cm/s (scripts/contact_flicker.py).
PAD_SOLIMP = (0.7, 0.9, 0.001, 0.5, 2.0)
MUJOCO_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)  # MuJoCo's default, for comparisons
# The felt decides its contacts' softness, whatever it touches (surface, board).
PAD_PRIORITY = 1


def add_tool(flange: mujoco.MjsBody) -> mujoco.MjsBody:
    """Mount the tool on ``flange`` (link7); return the pad body.

    Adds the sites the controller and sensors use:
    ``ft_sensor`` (sensor frame at the flange, axes = tool frame) and
    ``tcp`` (pad face centre at rest, axes = tool frame, z along the tool axis).
    """
    holder = flange.add_body(name="tool", pos=(0, 0, 0.107))
    holder.mass = HOLDER_MASS_KG
    holder.ipos = HOLDER_COM_M
    holder.inertia = (0.001, 0.0025, 0.0017)
    holder.explicitinertial = True
    holder.add_site(name="ft_sensor", pos=(0, 0, 0))
    holder.add_site(name="tcp", pos=(0, 0, PAD_FACE_FROM_FLANGE_M))
    holder.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=(0.03, 0.01, 0),
        pos=(0, 0, 0.01),
        rgba=(0.2, 0.2, 0.2, 1),
        contype=0,
        conaffinity=0,
    )
    shaft_len = PAD_FACE_FROM_FLANGE_M - 2 * PAD_HALF_THICKNESS_M - 0.02
    holder.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=(0.012, shaft_len / 2, 0),
        pos=(0, 0, 0.02 + shaft_len / 2),
        rgba=(0.5, 0.5, 0.55, 1),
        contype=0,
        conaffinity=0,
    )

    pad = holder.add_body(name="pad", pos=(0, 0, PAD_FACE_FROM_FLANGE_M - PAD_HALF_THICKNESS_M))
    pad.mass = PAD_MASS_KG
    pad.inertia = (5e-6, 5e-6, 1e-5)
    pad.explicitinertial = True
    pad.add_joint(
        name="pad_spring",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=(0, 0, 1),
        range=(-PAD_TRAVEL_M, PAD_TRAVEL_M),
        stiffness=PAD_SPRING_N_M,
        damping=PAD_DAMPING_N_S_M,
    )
    pad.add_geom(
        name="pad",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=(PAD_RADIUS_M, PAD_HALF_THICKNESS_M, 0),
        rgba=(0.1, 0.4, 0.9, 1),
        solref=PAD_SOLREF,
        solimp=PAD_SOLIMP,
        priority=PAD_PRIORITY,
        condim=PAD_CONDIM,
        contype=PAD_CONTYPE,
        conaffinity=PAD_CONTYPE,
    )
    # The touch sensor's zone: every contact of the pad lies inside this larger disc (with a
    # 2 mm margin, rim contacts of the sliding disc fell outside it now and then and read 0 N).
    pad.add_site(
        name="pad_touch",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=(PAD_RADIUS_M + 0.006, PAD_HALF_THICKNESS_M + 0.006, 0),
    )
    return pad


def tool_com_m() -> tuple[float, float, float]:
    """Centre of mass of holder + pad in the sensor (tool) frame, for load compensation."""
    pad_z = PAD_FACE_FROM_FLANGE_M - PAD_HALF_THICKNESS_M
    z = (HOLDER_COM_M[2] * HOLDER_MASS_KG + pad_z * PAD_MASS_KG) / TOOL_MASS_KG
    return (0.0, 0.0, z)


def add_ft_sensor(spec: mujoco.MjSpec) -> None:
    """A wrist F/T sensor: force and torque the tool exerts on the flange, in the tool frame."""
    spec.add_sensor(
        name="ft_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_sensor"
    )
    spec.add_sensor(
        name="ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_sensor"
    )
    # Contact detector: the summed normal force of the pad's contacts (not a wrist reading).
    spec.add_sensor(
        name="pad_touch", type=mujoco.mjtSensor.mjSENS_TOUCH, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="pad_touch"
    )
