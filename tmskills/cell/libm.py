"""sin, cos and exp of floats and arrays, computed by the C library one element at a time.

numpy evaluates some float64 functions with its own SIMD kernels where the CPU has the
instructions for them: on AVX-512 CPUs ``np.exp`` and ``np.log`` run numpy's AVX-512 kernels
(about 5 % of results one bit off the C library's) and, in builds linked with Intel's SVML,
``np.power``, ``np.arccos`` and others run SVML; elsewhere they call the C library. A plan
drawn with them on an AVX-512 machine would not be the plan drawn on an AVX2 one. Python's
``math`` always calls the C library, as MuJoCo and the compiled control loop do, so with
these the planner depends on the same library as the simulation and on nothing else.

They cost about 0.1 us per element: for the planner's few thousand values, not bulk data.
"""

from __future__ import annotations

import math

import numpy as np

_SIN = np.frompyfunc(math.sin, 1, 1)
_COS = np.frompyfunc(math.cos, 1, 1)
_EXP = np.frompyfunc(math.exp, 1, 1)


def _apply(ufunc, x):
    # frompyfunc returns Python floats in an object array (or one float for a scalar).
    return np.asarray(ufunc(np.asarray(x, dtype=float)), dtype=float)[()]


def sin(x):
    """The C library's sin, elementwise (rad)."""
    return _apply(_SIN, x)


def cos(x):
    """The C library's cos, elementwise (rad)."""
    return _apply(_COS, x)


def exp(x):
    """The C library's exp, elementwise."""
    return _apply(_EXP, x)
