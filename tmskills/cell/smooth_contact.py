"""The pad's contact with a height field, from the surface's smooth geometry instead of its prisms.

MuJoCo collides a height field prism by prism: a flat pad on a fine grid meets the prisms'
inner side walls (normals down to horizontal), and a plane cost 6-28 % more to wipe as a
height field than as a box, more the finer the grid. For the pair (height field, cylinder)
this module registers its own narrow phase in MuJoCo's collision table (``mjCOLLISIONFUNC``):
the field is read as the C1 surface that interpolates its samples (Catmull-Rom bicubic), and
the pad's face touches it where the face dips below that surface. The contact points,
normals and depths come from the smooth surface, so they converge as the grid is refined
and equal a box's on a plane; the solver, the cone, solref/solimp and everything after the
contacts stay MuJoCo's.

**Which contacts.** The pad face is sampled (centre and ``RINGS`` rings, 8 points per ring
index); of the samples below the surface, the one farthest along each of ``DIRECTIONS``
directions of the face (its x and y axes, both ways) becomes a contact. A flat pad on a
plane so touches at four rim points, as MuJoCo's box-cylinder collision does; a pad on a
bump touches at the few samples over it.

**Opt-in, per geom.** Only a height field whose first geom user value is ``SMOOTH_MARK``
(:func:`mark`) uses it; every other (height field, cylinder) pair goes on to MuJoCo's own
function, which this one calls. :func:`install` puts it in the table of this process; the
scene calls it before compiling a cell, so fork pools, Ray workers, vector and unpickled
environments all get it. The face modelled is the cylinder's disc that faces the field; a
cylinder lying on its side is not a pad and is not modelled.
"""

from __future__ import annotations

import llvmlite.binding as llvm
import mujoco
import numpy as np
from llvmlite import ir
from numba import cfunc, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from tmskills import mujoco_c
from tmskills.mujoco_c import MujocoBoundaryError, load_f32, load_f64, load_i32, load_i64, store_f64

SMOOTH_MARK = 20251.0  # geom user value 0 of a height field that collides smoothly
RINGS = 3  # rings of face samples: 1 + 8 + 16 + 24 = 49 points
DIRECTIONS = 4  # contacts per pad: the extreme penetrating samples along these directions
MAX_CONTACTS = DIRECTIONS

_HFIELD, _CYLINDER = int(mujoco.mjtGeom.mjGEOM_HFIELD), int(mujoco.mjtGeom.mjGEOM_CYLINDER)
_SLOT = _HFIELD * int(mujoco.mjtGeom.mjNGEOMTYPES) + _CYLINDER
_FALLBACK_SYMBOL = "tmskills_hfield_cylinder_fallback"
_PRECONTACT_FIELDS = [("dist", (1,)), ("pos", (3,)), ("normal", (3,)), ("tangent", (3,))]
PRECONTACT_BYTES = 80  # mjPreContact: the ten doubles above, what a narrow phase writes


def mark(spec: mujoco.MjSpec, geom: mujoco.MjsGeom) -> None:
    """Make ``geom`` (a height field of ``spec``) collide with cylinders through this module."""
    spec.nuser_geom = max(spec.nuser_geom, 1)
    geom.userdata = [SMOOTH_MARK] + [0.0] * (spec.nuser_geom - 1)


def unmark(model: mujoco.MjModel) -> None:
    """Back to MuJoCo's own prism-by-prism contact for every height field of ``model`` (for
    comparisons: ``scripts/contact_model.py --prisms``)."""
    model.geom_user[:] = 0.0


# ------------------------------------------------------------------------ the layout it reads
_MODEL_POINTERS = (
    "geom_user",
    "geom_dataid",
    "geom_size",
    "hfield_size",
    "hfield_nrow",
    "hfield_ncol",
    "hfield_adr",
    "hfield_data",
)
_DATA_POINTERS = ("geom_xpos", "geom_xmat")
(L_NUSER, L_USER, L_DATAID, L_SIZE, L_HSIZE, L_HROW, L_HCOL, L_HADR, L_HDATA, L_XPOS, L_XMAT) = range(11)


def _layout() -> tuple[int, ...]:
    """Byte offsets of the fields read, in the order of the ``L_*`` indices (checked)."""
    from mujoco.introspect import structs

    pre = [(f.name, getattr(f.type, "extents", (1,))) for f in structs.STRUCTS["mjPreContact"].fields]
    if pre != _PRECONTACT_FIELDS:
        raise MujocoBoundaryError(f"mjPreContact is {pre}; the smooth narrow phase writes {_PRECONTACT_FIELDS}")
    probe = mujoco.MjModel.from_xml_string(
        '<mujoco><size nuser_geom="2"/><asset><hfield name="h" nrow="3" ncol="4" size="1 1 1 .1"/>'
        '</asset><worldbody><geom type="hfield" hfield="h"/><body><freejoint/>'
        '<geom type="cylinder" size=".1 .1"/></body></worldbody></mujoco>'
    )
    model = mujoco_c.field_offsets(probe, "mjModel", ("nuser_geom", *_MODEL_POINTERS))
    data = mujoco_c.field_offsets(mujoco.MjData(probe), "mjData", _DATA_POINTERS)
    return (model["nuser_geom"], *(model[n] for n in _MODEL_POINTERS), *(data[n] for n in _DATA_POINTERS))


LAYOUT = np.array(_layout(), dtype=np.int64)


# ------------------------------------------------------------------------ the smooth surface
@njit(cache=True, inline="always")
def _catmull_rom(t):
    """Weights of the four samples around t in [0, 1] and their derivatives (C1 cubic)."""
    t2 = t * t
    t3 = t2 * t
    return (
        -0.5 * t3 + t2 - 0.5 * t,
        1.5 * t3 - 2.5 * t2 + 1.0,
        -1.5 * t3 + 2.0 * t2 + 0.5 * t,
        0.5 * t3 - 0.5 * t2,
        -1.5 * t2 + 2.0 * t - 0.5,
        4.5 * t2 - 5.0 * t,
        -4.5 * t2 + 4.0 * t + 0.5,
        1.5 * t2 - t,
    )


@njit(cache=True, inline="always")
def _column_sample(data, ncol, r, c):
    """Normalised height at (row r, column c); one column past a border it is extrapolated
    linearly (2 z_0 - z_1), so the interpolant keeps the border's slope."""
    if c < 0:
        return 2.0 * load_f32(data + 4 * r * ncol) - load_f32(data + 4 * (r * ncol + 1))
    if c >= ncol:
        return 2.0 * load_f32(data + 4 * (r * ncol + ncol - 1)) - load_f32(data + 4 * (r * ncol + ncol - 2))
    return load_f32(data + 4 * (r * ncol + c))


@njit(cache=True, inline="always")
def _sample(data, nrow, ncol, r, c):
    """Normalised height at (r, c), extrapolated linearly one sample past any border."""
    if r < 0:
        return 2.0 * _column_sample(data, ncol, 0, c) - _column_sample(data, ncol, 1, c)
    if r >= nrow:
        return 2.0 * _column_sample(data, ncol, nrow - 1, c) - _column_sample(data, ncol, nrow - 2, c)
    return _column_sample(data, ncol, r, c)


@njit(cache=True)
def surface_height(data, nrow, ncol, sx, sy, sz, x, y, out) -> bool:
    """Height and slope of the interpolant at (x, y) of the field's frame; False outside it.

    ``data``: address of the field's ``nrow`` x ``ncol`` float samples (rows along y), as
    MuJoCo stores them (normalised, times ``sz``); ``out`` = (z, dz/dx, dz/dy).
    """
    if x < -sx or x > sx or y < -sy or y > sy:
        return False
    fx = (x + sx) / (2.0 * sx) * (ncol - 1)
    fy = (y + sy) / (2.0 * sy) * (nrow - 1)
    c0 = min(int(fx), ncol - 2)
    r0 = min(int(fy), nrow - 2)
    wx = _catmull_rom(fx - c0)
    wy = _catmull_rom(fy - r0)
    z = 0.0
    dzx = 0.0
    dzy = 0.0
    for a in range(4):
        row = 0.0
        row_dx = 0.0
        for b in range(4):
            value = _sample(data, nrow, ncol, r0 - 1 + a, c0 - 1 + b)
            row += wx[b] * value
            row_dx += wx[4 + b] * value
        z += wy[a] * row
        dzx += wy[a] * row_dx
        dzy += wy[4 + a] * row
    out[0] = sz * z
    out[1] = sz * dzx * (ncol - 1) / (2.0 * sx)
    out[2] = sz * dzy * (nrow - 1) / (2.0 * sy)
    return True


@njit(cache=True)
def pad_contacts(m, d, g1, g2, margin, layout, found) -> int:
    """Contacts of the cylinder ``g2`` with the smooth height field ``g1``.

    ``m``, ``d``: addresses of mjModel and mjData; ``layout``: :data:`LAYOUT`. Writes one row
    of ``found`` per contact (world frame): the face point (3), the surface normal there,
    pointing out of the field (3), and the signed distance (m, < 0: penetration); returns
    how many (at most ``MAX_CONTACTS``).
    """
    field = load_i32(load_i64(m + layout[L_DATAID]) + 4 * g1)
    size = load_i64(m + layout[L_HSIZE]) + 32 * field
    sx, sy, sz = load_f64(size), load_f64(size + 8), load_f64(size + 16)
    nrow = load_i32(load_i64(m + layout[L_HROW]) + 4 * field)
    ncol = load_i32(load_i64(m + layout[L_HCOL]) + 4 * field)
    data = load_i64(m + layout[L_HDATA]) + 4 * load_i32(load_i64(m + layout[L_HADR]) + 4 * field)
    pos1 = load_i64(d + layout[L_XPOS]) + 24 * g1
    pos2 = load_i64(d + layout[L_XPOS]) + 24 * g2
    mat1 = load_i64(d + layout[L_XMAT]) + 72 * g1
    mat2 = load_i64(d + layout[L_XMAT]) + 72 * g2
    pad_size = load_i64(m + layout[L_SIZE]) + 24 * g2
    radius, half = load_f64(pad_size), load_f64(pad_size + 8)
    R1 = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R1[i, j] = load_f64(mat1 + 8 * (3 * i + j))
    # The pad in the field's frame: centre c and axes (columns of R1^T R2).
    c = np.empty(3)
    axes = np.empty((3, 3))
    for i in range(3):
        acc = 0.0
        for k in range(3):
            acc += R1[k, i] * (load_f64(pos2 + 8 * k) - load_f64(pos1 + 8 * k))
        c[i] = acc
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += R1[k, i] * load_f64(mat2 + 8 * (3 * k + j))
            axes[i, j] = acc
    # The face whose outward normal points down, into the field.
    side = 1.0 if axes[2, 2] < 0.0 else -1.0
    best = np.full(DIRECTIONS, -np.inf)
    keep = np.full((DIRECTIONS, 8), -1.0)  # x, y, z, normal (3), distance, sample index
    height = np.empty(3)
    index = 0
    for ring in range(RINGS + 1):
        count = 1 if ring == 0 else 8 * ring
        r = radius * ring / RINGS
        for k in range(count):
            index += 1
            u = r * np.cos(2.0 * np.pi * k / count)
            v = r * np.sin(2.0 * np.pi * k / count)
            p0 = c[0] + side * half * axes[0, 2] + u * axes[0, 0] + v * axes[0, 1]
            p1 = c[1] + side * half * axes[1, 2] + u * axes[1, 0] + v * axes[1, 1]
            p2 = c[2] + side * half * axes[2, 2] + u * axes[2, 0] + v * axes[2, 1]
            if not surface_height(data, nrow, ncol, sx, sy, sz, p0, p1, height):
                continue
            nz = 1.0 / np.sqrt(1.0 + height[1] * height[1] + height[2] * height[2])
            dist = (p2 - height[0]) * nz  # to first order, the distance along the normal
            if dist >= margin:
                continue
            for q in range(DIRECTIONS):
                score = u * np.cos(2.0 * np.pi * q / DIRECTIONS) + v * np.sin(2.0 * np.pi * q / DIRECTIONS)
                if score > best[q] + 1e-12:
                    best[q] = score
                    keep[q, 0], keep[q, 1], keep[q, 2] = p0, p1, p2
                    keep[q, 3], keep[q, 4], keep[q, 5] = -height[1] * nz, -height[2] * nz, nz
                    keep[q, 6], keep[q, 7] = dist, index
    n = 0
    for q in range(DIRECTIONS):
        duplicate = False
        for e in range(q):
            duplicate = duplicate or keep[e, 7] == keep[q, 7]
        if keep[q, 7] < 0.0 or duplicate:
            continue
        for i in range(3):
            point = load_f64(pos1 + 8 * i)
            normal = 0.0
            for k in range(3):
                point += R1[i, k] * keep[q, k]
                normal += R1[i, k] * keep[q, 3 + k]
            found[n, i] = point
            found[n, 3 + i] = normal
        found[n, 6] = keep[q, 6]
        n += 1
    return n


# ------------------------------------------------------------------------ the narrow phase
@intrinsic
def _fallback(typingctx, m, d, con, g1, g2, margin):
    """MuJoCo's own (height field, cylinder) function, by a symbol :func:`install` defines.

    A symbol rather than a constant address keeps the compiled code free of this process's
    addresses, so numba can cache it on disk.
    """

    def codegen(context, builder, signature, args):
        voidp, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(i32, [voidp, voidp, voidp, i32, i32, ir.DoubleType()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, _FALLBACK_SYMBOL)
        pointers = [builder.inttoptr(a, voidp) for a in args[:3]]
        return builder.sext(builder.call(fn, [*pointers, args[3], args[4], args[5]]), ir.IntType(64))

    return types.int64(m, d, con, g1, g2, margin), codegen


def _compile(layout: tuple[int, ...]):
    """The narrow phase as a C function; ``layout`` (part of numba's cache key) are the offsets."""
    nuser_at, user_at = layout[L_NUSER], layout[L_USER]
    offsets = np.array(layout, dtype=np.int64)

    @cfunc(types.int32(types.int64, types.int64, types.int64, types.int32, types.int32, types.float64), cache=True)
    def collide(m, d, con, g1, g2, margin):
        nuser = load_i64(m + nuser_at)
        if nuser < 1 or load_f64(load_i64(m + user_at) + 8 * g1 * nuser) != SMOOTH_MARK:
            return _fallback(m, d, con, g1, g2, margin)
        found = np.empty((MAX_CONTACTS, 7))
        n = pad_contacts(m, d, g1, g2, margin, offsets, found)
        for q in range(n):
            out = con + PRECONTACT_BYTES * q
            store_f64(out, found[q, 6])
            for i in range(3):
                # MuJoCo's contact point lies midway between the surfaces; the normal points
                # from geom 1 (the field) to geom 2 (the pad); the tangent is left to MuJoCo.
                store_f64(out + 8 + 8 * i, found[q, i] - 0.5 * found[q, 6] * found[q, 3 + i])
                store_f64(out + 32 + 8 * i, found[q, 3 + i])
                store_f64(out + 56 + 8 * i, 0.0)
        return n

    return collide


_installed: dict = {}


def install() -> None:
    """Register the smooth narrow phase for (height field, cylinder) in this process (once).

    Checks it on a probe (a cylinder resting 0.1 mm into a marked flat field must touch at
    four points, at that depth, along the field's normal) and raises
    :class:`MujocoBoundaryError` otherwise.
    """
    if _installed:
        return
    table = mujoco_c.collision_table()
    llvm.add_symbol(_FALLBACK_SYMBOL, table[_SLOT])
    collide = _compile(tuple(int(x) for x in LAYOUT))
    _installed.update(collide=collide, fallback=table[_SLOT])
    table[_SLOT] = collide.address
    _check()


def _check() -> None:
    spec = mujoco.MjSpec()
    field = spec.add_hfield(name="field", size=(0.1, 0.1, 0.01, 0.01), nrow=5, ncol=5)
    field.userdata = [0.0] * 25  # MuJoCo rescales a field's samples to [0, 1]: keep it flat at 0
    mark(spec, spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="field"))
    body = spec.worldbody.add_body(pos=(0.0, 0.0, 0.01 - 1e-4))
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=(0.02, 0.01, 0.0))
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    contacts = [data.contact[i] for i in range(data.ncon)]
    if not (len(contacts) == 4 and all(abs(c.dist + 1e-4) < 1e-9 and abs(c.frame[2] - 1.0) < 1e-12 for c in contacts)):
        raise MujocoBoundaryError(
            "the smooth height-field contact, tried on a probe, is wrong: "
            f"{[(c.dist, tuple(c.frame[:3])) for c in contacts]}"
        )
