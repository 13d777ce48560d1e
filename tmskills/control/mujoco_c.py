"""MuJoCo's C functions, callable from numba-compiled code that numba can cache on disk.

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
    "mj_step1": [_P, _P],                             # (const mjModel*, mjData*)
    "mj_step2": [_P, _P],                             # (const mjModel*, mjData*)
    "mj_jacSite": [_P, _P, _P, _P, ctypes.c_int],     # (m, d, jacp, jacr, int site)
}
F_STEP1, F_STEP2, F_JACSITE = range(3)                # rows of FUNCTIONS


class MujocoBoundaryError(ImportError):
    """The MuJoCo installed does not offer what the compiled loop calls."""

    def __init__(self, problem: str):
        super().__init__(f"tmskills cannot drive this MuJoCo ({mujoco.__version__}): {problem}. Fix: {FIX}")


def _load_library() -> ctypes.CDLL:
    folder = os.path.dirname(mujoco.__file__)
    candidates = sorted(glob.glob(os.path.join(folder, "libmujoco.so*"))
                        + glob.glob(os.path.join(folder, "libmujoco*.dylib"))
                        + glob.glob(os.path.join(folder, "mujoco.dll")))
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
        raise MujocoBoundaryError(f"the C library {lib._name} is version {c_version}, "
                                  f"the Python package {mujoco.__version__}")
    for name in ("MjModel", "MjData"):
        if not hasattr(getattr(mujoco, name), "_address"):
            raise MujocoBoundaryError(f"mujoco.{name} has no _address (the raw C pointer)")
    # The addresses and signatures, tried on a pendulum: a step and a Jacobian through the
    # C library must be what the bindings compute.
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="hinge" axis="0 1 0"/>'
        '<geom type="capsule" size=".05" fromto="0 0 0 0 0 -1"/><site name="tip" pos="0 0 -1"/></body></worldbody></mujoco>')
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
    if not (data.time == ref.time > 0 and np.array_equal(data.qvel, ref.qvel)
            and np.array_equal(jacp, ref_jacp) and np.array_equal(jacr, ref_jacr) and jacp.any()):
        raise MujocoBoundaryError("a step or Jacobian through the C library's "
                                  f"{', '.join(SIGNATURES)} differs from the bindings'")


_lib = _load_library()
for _name, _args in SIGNATURES.items():
    if hasattr(_lib, _name):
        getattr(_lib, _name).argtypes, getattr(_lib, _name).restype = _args, None
check_boundary(_lib)

FUNCTIONS = np.array([ctypes.cast(getattr(_lib, name), ctypes.c_void_p).value for name in SIGNATURES],
                     dtype=np.uint64)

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
        _c_call(builder, args[0], [_VOID_PTR, _VOID_PTR],
                [builder.inttoptr(args[1], _VOID_PTR), builder.inttoptr(args[2], _VOID_PTR)])
        return context.get_dummy_value()

    return types.void(address, a, b), codegen


@intrinsic
def _call_void_ppppi(typingctx, address, a, b, c, d, n):
    """``void f(void *a, void *b, void *c, void *d, int n)`` at ``address``."""
    if not all(isinstance(t, types.Integer) for t in (address, a, b, c, d, n)):
        return None

    def codegen(context, builder, signature, args):
        n32 = context.cast(builder, args[5], signature.args[5], types.int32)
        _c_call(builder, args[0], [_VOID_PTR] * 4 + [ir.IntType(32)],
                [builder.inttoptr(v, _VOID_PTR) for v in args[1:5]] + [n32])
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
