"""MuJoCo's C functions, callable from numba-compiled code.

The 1 kHz loop (UFIC + tank + physics) runs entirely in compiled code: numpy's
per-call overhead would otherwise cost about three times the physics step
(see ``scripts/bench_env.py``). We call the very library the ``mujoco`` Python
package ships, on the same ``mjModel``/``mjData`` the bindings own, so the Python
objects stay the single source of truth. Pointers travel as ``size_t``: the same
width and calling convention as a pointer on every platform MuJoCo supports.
"""

from __future__ import annotations

import ctypes
import glob
import os

import mujoco


def _load_library() -> ctypes.CDLL:
    folder = os.path.dirname(mujoco.__file__)
    candidates = sorted(glob.glob(os.path.join(folder, "libmujoco.so*"))
                        + glob.glob(os.path.join(folder, "libmujoco*.dylib"))
                        + glob.glob(os.path.join(folder, "mujoco.dll")))
    if not candidates:
        raise ImportError(f"no MuJoCo shared library found beside the mujoco package in {folder}")
    return ctypes.CDLL(candidates[0])


_lib = _load_library()
_ptr = ctypes.c_size_t

mj_step1 = _lib.mj_step1
mj_step1.argtypes = [_ptr, _ptr]
mj_step1.restype = None

mj_step2 = _lib.mj_step2
mj_step2.argtypes = [_ptr, _ptr]
mj_step2.restype = None

mj_jacSite = _lib.mj_jacSite
mj_jacSite.argtypes = [_ptr, _ptr, _ptr, _ptr, ctypes.c_int]
mj_jacSite.restype = None
