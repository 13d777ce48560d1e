"""MuJoCo's C library from numba-compiled code that numba can cache on disk: its functions,
and the fields of its structs that compiled code reads or writes.

The 1 kHz loop (UFIC + tank + physics) runs entirely in compiled code: numpy's
per-call overhead would otherwise cost about three times the physics step
(see ``scripts/bench_env.py``). We call the very library the ``mujoco`` Python
package ships, on the same ``mjModel``/``mjData`` the bindings own, so the Python
objects stay the single source of truth.

The loop gets the C functions' addresses as integers (``FUNCTIONS``, read at run time)
and calls them through the small intrinsics below (inttoptr + call). Nothing specific to
one process is compiled into the machine code, so it can be cached: ctypes function
pointers, compiled in as constants, made numba refuse to cache the loop.

This boundary rests on what the bindings do not promise: the private
``MjModel._address``/``MjData._address``, a C library beside the package of the same
version, and the C signatures written here. :func:`check_boundary` verifies all three when
this module is imported, and raises one ``ImportError`` naming the fix.
"""

from __future__ import annotations

import ctypes
import glob
import os

import mujoco
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

# The range pyproject.toml pins; tested with 4.0.1.
SUPPORTED = ">=4.0,<4.1"
FIX = f"install a MuJoCo tmskills is tested with: pip install 'mujoco{SUPPORTED}'"

# C signatures, from mujoco.h (pointers travel as size_t: their width on every platform
# MuJoCo supports). mj_versionString is used only by the check.
_P = ctypes.c_size_t
SIGNATURES = {
    "mj_step1": [_P, _P],  # (const mjModel*, mjData*)
    "mj_step2": [_P, _P],  # (const mjModel*, mjData*)
    "mj_jacSite": [_P, _P, _P, _P, ctypes.c_int],  # (m, d, jacp, jacr, int site)
    "mj_kinematics": [_P, _P],  # (const mjModel*, mjData*)
    "mj_comPos": [_P, _P],  # (const mjModel*, mjData*)
}
F_STEP1, F_STEP2, F_JACSITE, F_KINEMATICS, F_COMPOS = range(5)  # rows of FUNCTIONS


class MujocoBoundaryError(ImportError):
    """The MuJoCo installed does not offer what the compiled loop calls."""

    def __init__(self, problem: str):
        super().__init__(f"tmskills cannot drive this MuJoCo ({mujoco.__version__}): {problem}. Fix: {FIX}")


def _load_library() -> ctypes.CDLL:
    folder = os.path.dirname(mujoco.__file__)
    candidates = sorted(
        glob.glob(os.path.join(folder, "libmujoco.so*"))
        + glob.glob(os.path.join(folder, "libmujoco*.dylib"))
        + glob.glob(os.path.join(folder, "mujoco.dll"))
    )
    if not candidates:
        raise MujocoBoundaryError(f"no MuJoCo shared library beside the mujoco package in {folder}")
    return ctypes.CDLL(candidates[0])


def check_boundary(lib: ctypes.CDLL) -> None:
    """Raise :class:`MujocoBoundaryError` unless the loop's assumptions about MuJoCo hold."""
    missing = [name for name in [*SIGNATURES, "mj_versionString"] if not hasattr(lib, name)]
    if missing:
        raise MujocoBoundaryError(f"the C library {lib._name} lacks {', '.join(missing)}")
    lib.mj_versionString.restype = ctypes.c_char_p
    lib.mj_versionString.argtypes = []
    c_version = lib.mj_versionString().decode()
    if c_version != mujoco.__version__:
        raise MujocoBoundaryError(
            f"the C library {lib._name} is version {c_version}, the Python package {mujoco.__version__}"
        )
    for name in ("MjModel", "MjData"):
        if not hasattr(getattr(mujoco, name), "_address"):
            raise MujocoBoundaryError(f"mujoco.{name} has no _address (the raw C pointer)")
    # The addresses and signatures, tried on a pendulum: a step and a Jacobian through the
    # C library must be what the bindings compute.
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="hinge" axis="0 1 0"/>'
        '<geom type="capsule" size=".05" fromto="0 0 0 0 0 -1"/><site name="tip" pos="0 0 -1"/>'
        "</body></worldbody></mujoco>"
    )
    data = mujoco.MjData(model)
    data.qpos[0] = 0.5
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    lib.mj_step1(model._address, data._address)
    lib.mj_jacSite(model._address, data._address, jacp.ctypes.data, jacr.ctypes.data, 0)
    lib.mj_step2(model._address, data._address)
    ref = mujoco.MjData(model)
    ref.qpos[0] = 0.5
    ref_jacp, ref_jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_step1(model, ref)
    mujoco.mj_jacSite(model, ref, ref_jacp, ref_jacr, 0)
    mujoco.mj_step2(model, ref)
    if not (
        data.time == ref.time > 0
        and np.array_equal(data.qvel, ref.qvel)
        and np.array_equal(jacp, ref_jacp)
        and np.array_equal(jacr, ref_jacr)
        and jacp.any()
    ):
        raise MujocoBoundaryError(
            f"a step or Jacobian through the C library's {', '.join(SIGNATURES)} differs from the bindings'"
        )


_lib = _load_library()
for _name, _args in SIGNATURES.items():
    if hasattr(_lib, _name):
        getattr(_lib, _name).argtypes, getattr(_lib, _name).restype = _args, None
check_boundary(_lib)

FUNCTIONS = np.array([ctypes.cast(getattr(_lib, name), ctypes.c_void_p).value for name in SIGNATURES], dtype=np.uint64)

_VOID_PTR = ir.IntType(8).as_pointer()


def _c_call(builder, address, arg_types, args) -> None:
    fn_type = ir.FunctionType(ir.VoidType(), arg_types)
    builder.call(builder.inttoptr(address, fn_type.as_pointer()), args)


@intrinsic
def _call_void_pp(typingctx, address, a, b):
    """``void f(void *a, void *b)`` at ``address``; a, b: addresses as integers."""
    if not all(isinstance(t, types.Integer) for t in (address, a, b)):
        return None

    def codegen(context, builder, signature, args):
        _c_call(
            builder,
            args[0],
            [_VOID_PTR, _VOID_PTR],
            [builder.inttoptr(args[1], _VOID_PTR), builder.inttoptr(args[2], _VOID_PTR)],
        )
        return context.get_dummy_value()

    return types.void(address, a, b), codegen


@intrinsic
def _call_void_ppppi(typingctx, address, a, b, c, d, n):
    """``void f(void *a, void *b, void *c, void *d, int n)`` at ``address``."""
    if not all(isinstance(t, types.Integer) for t in (address, a, b, c, d, n)):
        return None

    def codegen(context, builder, signature, args):
        n32 = context.cast(builder, args[5], signature.args[5], types.int32)
        _c_call(
            builder,
            args[0],
            [_VOID_PTR] * 4 + [ir.IntType(32)],
            [builder.inttoptr(v, _VOID_PTR) for v in args[1:5]] + [n32],
        )
        return context.get_dummy_value()

    return types.void(address, a, b, c, d, n), codegen


@njit(cache=True, inline="always")
def mj_step1(functions, m, d):
    _call_void_pp(functions[F_STEP1], m, d)


@njit(cache=True, inline="always")
def mj_step2(functions, m, d):
    _call_void_pp(functions[F_STEP2], m, d)


@njit(cache=True, inline="always")
def mj_jacSite(functions, m, d, jacp, jacr, site):
    _call_void_ppppi(functions[F_JACSITE], m, d, jacp, jacr, site)


@njit(cache=True, inline="always")
def mj_kinematics(functions, m, d):
    _call_void_pp(functions[F_KINEMATICS], m, d)


@njit(cache=True, inline="always")
def mj_comPos(functions, m, d):
    _call_void_pp(functions[F_COMPOS], m, d)


# ------------------------------------------------------------- reading and writing C memory
# For compiled code that MuJoCo calls (the smooth narrow phase, tmskills.cell.smooth_contact):
# it gets raw mjModel/mjData pointers, so it reads their fields at byte offsets (field_offsets).
@intrinsic
def load_f64(typingctx, address):
    """The double at ``address``."""

    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.DoubleType().as_pointer()))

    return types.float64(address), codegen


@intrinsic
def load_f32(typingctx, address):
    """The float at ``address``, widened to a double."""

    def codegen(context, builder, signature, args):
        value = builder.load(builder.inttoptr(args[0], ir.FloatType().as_pointer()))
        return builder.fpext(value, ir.DoubleType())

    return types.float64(address), codegen


@intrinsic
def load_i32(typingctx, address):
    """The int at ``address``, widened to 64 bits."""

    def codegen(context, builder, signature, args):
        value = builder.load(builder.inttoptr(args[0], ir.IntType(32).as_pointer()))
        return builder.sext(value, ir.IntType(64))

    return types.int64(address), codegen


@intrinsic
def load_i64(typingctx, address):
    """The 64-bit integer (a size or a pointer) at ``address``."""

    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.IntType(64).as_pointer()))

    return types.int64(address), codegen


@intrinsic
def store_f64(typingctx, address, value):
    """Write the double ``value`` at ``address``."""

    def codegen(context, builder, signature, args):
        builder.store(args[1], builder.inttoptr(args[0], ir.DoubleType().as_pointer()))
        return context.get_dummy_value()

    return types.void(address, value), codegen


# Sizes of the C types MuJoCo's structs are made of (x86-64 and arm64 alike; mjtNum double).
_C_SIZES = {
    "mjtNum": 8,
    "double": 8,
    "float": 4,
    "int": 4,
    "unsigned int": 4,
    "mjtSize": 8,
    "size_t": 8,
    "uintptr_t": 8,
    "uint64_t": 8,
    "mjtByte": 1,
    "mjtBool": 1,
    "char": 1,
    "unsigned char": 1,
}


def _size_and_alignment(t) -> tuple[int, int]:
    """sizeof and alignof of a type of MuJoCo's introspection module, by C's layout rules."""
    from mujoco.introspect import enums, structs

    kind = type(t).__name__
    if kind == "PointerType":
        return 8, 8
    if kind == "ArrayType":
        size, align = _size_and_alignment(t.inner_type)
        return size * int(np.prod(t.extents)), align
    if kind == "AnonymousStructDecl":
        return _layout_of(t.fields)[1:]
    if t.name in _C_SIZES:
        return _C_SIZES[t.name], _C_SIZES[t.name]
    if t.name in structs.STRUCTS:
        return _layout_of(structs.STRUCTS[t.name].fields)[1:]
    if t.name in enums.ENUMS:
        return 4, 4
    raise MujocoBoundaryError(f"no C size known for the type {t.name}")


def _layout_of(fields) -> tuple[dict[str, int], int, int]:
    """Offsets of ``fields`` in their struct, the struct's size and its alignment."""
    offsets, offset, struct_align = {}, 0, 1
    for field in fields:
        size, align = _size_and_alignment(field.type)
        offset = -(-offset // align) * align
        offsets[field.name] = offset
        offset += size
        struct_align = max(struct_align, align)
    return offsets, -(-offset // struct_align) * struct_align, struct_align


def field_offsets(obj, struct: str, names: tuple[str, ...]) -> dict[str, int]:
    """Byte offsets in ``obj`` (an MjModel or MjData) of the fields ``names`` of ``struct``.

    Computed from MuJoCo's own declarations (``mujoco.introspect``) and checked on ``obj``:
    a pointer field must hold the address of the array the bindings expose, a size its value.
    """
    from mujoco.introspect import structs

    offsets, _, _ = _layout_of(structs.STRUCTS[struct].fields)
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, np.ndarray):
            expected = value.ctypes.data
            actual = ctypes.c_uint64.from_address(obj._address + offsets[name]).value
        else:
            expected, actual = int(value), ctypes.c_int64.from_address(obj._address + offsets[name]).value
        if actual != expected:
            raise MujocoBoundaryError(f"{struct}.{name} is not where its declaration puts it")
    return {name: offsets[name] for name in names}


def collision_table() -> ctypes.Array:
    """MuJoCo's narrow-phase table ``mjCOLLISIONFUNC[type1][type2]``, flattened (a data symbol)."""
    n = int(mujoco.mjtGeom.mjNGEOMTYPES)
    return (ctypes.c_void_p * (n * n)).in_dll(_lib, "mjCOLLISIONFUNC")
