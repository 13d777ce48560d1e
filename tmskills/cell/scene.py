"""The wiping cell: robot + tool + surface, composed in one place and compiled from ``MjSpec``."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from tmskills.cell import linalg, robot, smooth_contact, tool
from tmskills.cell.surfaces import Surface, get_surface
from tmskills.errors import UserError

SURFACE_CONTYPE = tool.PAD_CONTYPE | robot.ARM_CONTYPE
SURFACE_THICKNESS_M = 0.02


@dataclass(frozen=True)
class Cell:
    """A compiled wiping cell and the indices the controller needs."""

    model: mujoco.MjModel
    surface: Surface
    friction: float
    arm_qpos: np.ndarray  # qpos addresses of joint1..7
    arm_dofs: np.ndarray  # dof addresses of joint1..7
    tcp_site: int
    pad_geom: int
    surface_geoms: tuple[int, ...]
    ft_force_adr: int  # sensordata address of the F/T force (3), then its torque (3)
    touch_adr: int  # sensordata address of the pad's touch sensor
    pad_qpos: int  # qpos address of the pad's slide joint
    pad_rest_m: float  # its static sag under the pad's weight, tool pointing down
    board_contact_adr: int = -1  # sensordata address of the pad-board contact count; -1: no board


def build_spec(surface: Surface | str, friction: float = 0.4) -> mujoco.MjSpec:
    """Compose the cell's spec: Panda + tool at the world origin, the surface in front."""
    surface = get_surface(surface)
    if not 0.0 < friction <= 2.0:
        raise UserError(f"friction must be in (0, 2], got {friction}")
    spec = robot.base_spec()
    # Elliptic cones model the isotropic Coulomb friction of a felt pad better than the
    # default pyramid; sliding contact is steadier with them.
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480

    spec.worldbody.add_light(pos=(0.5, 0, 2.0), dir=(0, 0, -1), diffuse=(0.8, 0.8, 0.8))
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=(2, 2, 0.1),
        rgba=(0.35, 0.35, 0.38, 1),
        contype=0,
        conaffinity=0,
    )
    spec.worldbody.add_camera(name="side", pos=(0.45, -1.6, 0.95), xyaxes=(1, 0, 0, 0, 0.45, 0.9))

    flange = robot.add_panda(spec.worldbody)
    tool.add_tool(flange)
    robot.add_motors(spec)
    tool.add_ft_sensor(spec)
    _add_surface(spec, surface, friction)
    # The pad meets the surface with the surface's friction: MuJoCo takes the larger of
    # the two geoms' coefficients, so both carry mu.
    spec.geom("pad").friction = (friction, 0.005, 0.0001)
    return spec


def _add_surface(spec: mujoco.MjSpec, surface: Surface, friction: float) -> None:
    rot = surface.rotation
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    # A surface that moves (surface.drop) is a mocap body: the environment sets its pose.
    body = spec.worldbody.add_body(name="surface", pos=surface.center_m, quat=quat, mocap=surface.drop is not None)
    sx, sy = surface.size_m[0] / 2, surface.size_m[1] / 2
    common = dict(
        friction=(friction, 0.005, 0.0001),
        contype=SURFACE_CONTYPE,
        conaffinity=SURFACE_CONTYPE,
        rgba=(0.75, 0.6, 0.45, 1),
    )
    if surface.end_y_m is not None and not surface.is_flat:
        raise ValueError(f"surface {surface.name}: end_y_m is supported for flat surfaces only")
    if surface.is_flat:
        y_end = sy if surface.end_y_m is None else float(surface.end_y_m)
        # One box per rectangle of the patch; the first is named "surface", the others "surface_i".
        # A hole above a board is a pocket: its walls go down to the board.
        thick = (
            float(surface.board_drop_m) if surface.hole_m is not None and surface.board_drop_m else SURFACE_THICKNESS_M
        )
        for i, (x0, x1, y0, y1) in enumerate(_flat_pieces(sx, sy, y_end, surface.hole_m)):
            body.add_geom(
                name="surface" if i == 0 else f"surface_{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=((x1 - x0) / 2, (y1 - y0) / 2, thick / 2),
                pos=((x0 + x1) / 2, (y0 + y1) / 2, -thick / 2),
                **common,
            )
    else:
        _, _, z = surface.height_grid()
        z_min, z_max = float(z.min()), float(z.max())
        relief = max(z_max - z_min, 1e-6)
        hf = spec.add_hfield(
            name="surface_hf", size=(sx, sy, relief, SURFACE_THICKNESS_M), nrow=z.shape[0], ncol=z.shape[1]
        )
        hf.userdata = ((z - z_min) / relief).flatten().tolist()
        geom = body.add_geom(
            name="surface", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="surface_hf", pos=(0, 0, z_min), **common
        )
        # The pad touches the smooth surface through the samples, not the prisms between them.
        smooth_contact.mark(spec, geom)
    if surface.board_drop_m is not None:
        # A rigid board (MuJoCo's default, stiff contact) under the whole patch.
        body.add_geom(
            name="board",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=(sx, sy + 0.1, 0.01),
            pos=(0, 0, -surface.board_drop_m - 0.01),
            rgba=(0.3, 0.3, 0.35, 1),
            friction=(friction, 0.005, 0.0001),
            contype=SURFACE_CONTYPE,
            conaffinity=SURFACE_CONTYPE,
        )
        # How many contacts pad and board have, computed with the collisions (position stage):
        # the compiled loop reads whether the pad hit the board without scanning mjData.contact.
        spec.add_sensor(
            name="pad_board",
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname="pad",
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname="board",
            intprm=[1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND), 0, 1],
        )
    else:
        # A pedestal under the patch, for looks: it does not collide.
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=(sx, sy, 0.06),
            pos=(0, 0, -0.1 - SURFACE_THICKNESS_M),
            rgba=(0.5, 0.5, 0.5, 1),
            contype=0,
            conaffinity=0,
        )


def _flat_pieces(sx: float, sy: float, y_end: float, hole) -> list[tuple[float, float, float, float]]:
    """Rectangles (x0, x1, y0, y1) that cover the patch up to ``y_end``, less the hole."""
    if hole is None:
        return [(-sx, sx, -sy, y_end)]
    x0, x1, y0, y1 = hole
    pieces = [
        (-sx, sx, -sy, min(y0, y_end)),
        (-sx, sx, y1, y_end),  # before and after the hole
        (-sx, x0, y0, min(y1, y_end)),
        (x1, sx, y0, min(y1, y_end)),
    ]  # beside it
    return [p for p in pieces if p[1] - p[0] > 1e-9 and p[3] - p[2] > 1e-9]


def build_cell(surface: Surface | str, friction: float = 0.4) -> Cell:
    surface = get_surface(surface)
    smooth_contact.install()  # in every process that builds a cell: workers, unpickled envs
    model = build_spec(surface, friction).compile()
    if model.sensor("ft_torque").id != model.sensor("ft_force").id + 1:
        raise RuntimeError("the F/T torque must follow the force in sensordata")
    joint_ids = [model.joint(n).id for n in robot.JOINT_NAMES]
    return Cell(
        model=model,
        surface=surface,
        friction=friction,
        arm_qpos=np.array([model.jnt_qposadr[j] for j in joint_ids]),
        arm_dofs=np.array([model.jnt_dofadr[j] for j in joint_ids]),
        tcp_site=model.site("tcp").id,
        pad_geom=model.geom("pad").id,
        surface_geoms=tuple(
            g
            for g in range(model.ngeom)
            if model.geom(g).name == "surface" or model.geom(g).name.startswith("surface_")
        ),
        ft_force_adr=int(model.sensor_adr[model.sensor("ft_force").id]),
        touch_adr=int(model.sensor_adr[model.sensor("pad_touch").id]),
        pad_qpos=int(model.jnt_qposadr[model.joint("pad_spring").id]),
        pad_rest_m=tool.PAD_MASS_KG * float(linalg.norm(model.opt.gravity)) / tool.PAD_SPRING_N_M,
        board_contact_adr=int(model.sensor_adr[model.sensor("pad_board").id])
        if surface.board_drop_m is not None
        else -1,
    )
