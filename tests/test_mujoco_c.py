"""The boundary to MuJoCo's C library: the start-up check, and calls from compiled code."""

import mujoco
import numpy as np
import pytest
from numba import njit

from tmskills import mujoco_c as mjc

PENDULUM = (
    '<mujoco><worldbody><body><joint type="hinge" axis="0 1 0"/>'
    '<geom type="capsule" size=".05" fromto="0 0 0 0 0 -1"/><site pos="0 0 -1"/></body>'
    "</worldbody></mujoco>"
)


class _Lib:
    """The real C library, less or with other symbols."""

    def __init__(self, drop=(), **override):
        self._name, self._drop, self._override = mjc._lib._name, set(drop), override

    def __getattr__(self, name):
        if name in self._drop:
            raise AttributeError(name)
        return self._override.get(name) or getattr(mjc._lib, name)


def test_the_installed_mujoco_passes_the_check():
    mjc.check_boundary(mjc._lib)
    assert issubclass(mjc.MujocoBoundaryError, ImportError)


def test_a_missing_symbol_is_one_error_naming_the_fix():
    with pytest.raises(mjc.MujocoBoundaryError, match=r"lacks mj_jacSite.*Fix: .*pip install 'mujoco>=4\.0,<4\.1'"):
        mjc.check_boundary(_Lib(drop={"mj_jacSite"}))


def test_a_library_of_another_version_is_refused():
    def old_version():
        return b"3.2.0"

    with pytest.raises(mjc.MujocoBoundaryError, match=rf"version 3\.2\.0, the Python package {mujoco.__version__}"):
        mjc.check_boundary(_Lib(mj_versionString=old_version))


def test_bindings_without_the_raw_pointer_are_refused(monkeypatch):
    class Model:  # no _address
        pass

    monkeypatch.setattr(mjc.mujoco, "MjModel", Model)
    with pytest.raises(mjc.MujocoBoundaryError, match="MjModel has no _address"):
        mjc.check_boundary(mjc._lib)


@njit
def _step_with_jacobian(fns, m, d, jacp, jacr):
    mjc.mj_step1(fns, m, d)
    mjc.mj_jacSite(fns, m, d, jacp.ctypes.data, jacr.ctypes.data, 0)
    mjc.mj_step2(fns, m, d)


def test_compiled_calls_do_what_the_bindings_do():
    model = mujoco.MjModel.from_xml_string(PENDULUM)
    ours, ref = mujoco.MjData(model), mujoco.MjData(model)
    ours.qpos[0] = ref.qpos[0] = 0.5
    jac = [np.zeros((3, model.nv)) for _ in range(4)]
    for _ in range(3):
        _step_with_jacobian(mjc.FUNCTIONS, model._address, ours._address, jac[0], jac[1])
        mujoco.mj_step1(model, ref)
        mujoco.mj_jacSite(model, ref, jac[2], jac[3], 0)
        mujoco.mj_step2(model, ref)
    assert ours.time == ref.time > 0
    assert np.array_equal(ours.qpos, ref.qpos) and np.array_equal(ours.qvel, ref.qvel)
    assert np.array_equal(jac[0], jac[2]) and np.array_equal(jac[1], jac[3]) and jac[0].any()
