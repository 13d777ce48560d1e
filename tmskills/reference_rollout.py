"""The reference rollout: planned skills whose every bit each x86-64 machine must reproduce.

A case scans a surface, fits it, plans a skill on it, starts the arm by IK and runs
:data:`TICKS` 1 kHz ticks of the compiled loop (UFIC, tank, MuJoCo). Its fingerprint is the
tank energy and the pad pose after those ticks as exact hex floats (``float.hex``), with
digests of the plan and of the power labels, so that a difference also says where it began.

Bits, not a tolerance: sliding contact amplifies a difference in the last bit of the plan to
~1e-7 m of pad position within 0.3 s (the touch-down tick moves), so a machine either
reproduces the rollout exactly or visibly not at all. ``docs/reproducibility.md`` says which
machines must agree and why. ``scripts/reference_rollout.py`` prints, checks and rewrites the
stored fingerprints (:data:`STORED`), which ``tests/test_reproducible.py`` pins.
"""

from __future__ import annotations

import hashlib
import json
import platform
from pathlib import Path

import numpy as np

from tmskills.envs.wiping import WipingEnv
from tmskills.execute import execute_skill
from tmskills.skills.planner import line_across_centre, plan_on_surface

TICKS = 1000  # 1 s: the approach, touch-down, the force ramp and the first 0.4 s of wiping
FRICTION = 0.4
# A small tank: the energy drawn (~0.1 J) then shows in the tank's last bits (200 J's last bit
# is 3e-14 J, a 1 J tank's 2e-16 J).
TANK_J = 1.0
# Each case: the surface it runs on (box: the plane fit; height field: the MLS fit, the
# pattern's trigonometry and a curved contact) and how its skill is planned.
CASES = {
    "planar": ("planar", lambda: line_across_centre("planar", 5.0, 0.05, 0.12)),
    "curved": ("curved", lambda: plan_on_surface("curved", "spiral", 3, 5.0, 0.05, 4.0, scan_noise_m=0.0005)),
}
STORED = Path(__file__).resolve().parents[1] / "tests" / "reference_rollout.json"


def fingerprint(case: str) -> dict:
    """Run one case of :data:`CASES`; its result as exact hex floats and sha256 prefixes."""
    surface, plan = CASES[case]
    skill = plan()
    env = WipingEnv(surface, FRICTION, max_episode_s=TICKS * 1e-3)
    trace = execute_skill(env, skill, tank_energy_j=TANK_J)
    last = trace.steps - 1
    ticks = last * env.substeps
    if ticks != TICKS or trace.unstable:
        raise RuntimeError(f"reference case {case!r} ran {ticks} ticks (fault: {trace.fault}), not {TICKS}")
    return {
        "tank_energy_j": float(trace.tank_energy_j[last]).hex(),
        "pad_pos_m": [float(x).hex() for x in trace.pos[last]],
        "pad_quat": [float(x).hex() for x in trace.quat[last]],
        "plan_sha256": _digest(skill.position_m, skill.quat, skill.twist),
        "power_sha256": _digest(trace.power_w[: trace.steps]),
    }


def fingerprints() -> dict:
    """Every case's :func:`fingerprint`."""
    return {case: fingerprint(case) for case in CASES}


def environment() -> dict:
    """What the bits depend on besides the code (``docs/reproducibility.md``): versions, C library."""
    import mujoco
    import numba

    cpu = cpu_features()
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "mujoco": mujoco.__version__,
        "libc": " ".join(platform.libc_ver()),
        "machine": platform.machine(),
        "avx2_fma": bool(cpu.get("AVX2") and cpu.get("FMA3")),
    }


def cpu_features() -> dict[str, bool]:
    """numpy's table of this CPU's features (``AVX2``, ``FMA3``, ``AVX512F``, ...)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__  # type: ignore[import-not-found]  # compiled, no stub
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__  # type: ignore[no-redef]  # numpy 1's name of it
    return dict(__cpu_features__)


def load_stored(path: Path = STORED) -> dict:
    """The stored reference: ``{"environment": ..., "cases": {case: fingerprint}}``."""
    return json.loads(Path(path).read_text())


def differences(computed: dict, reference: dict, names=("here", "stored")) -> list[str]:
    """One line per value of ``computed`` (case -> fingerprint) unlike ``reference``'s."""
    lines = []
    for case, values in computed.items():
        for key, value in values.items():
            ref = reference.get(case, {}).get(key)
            if value != ref:
                lines.append(f"{case}.{key}: {_readable(value)} {names[0]}, {_readable(ref)} {names[1]}")
    return lines


def _readable(value):
    if isinstance(value, list):
        return [_readable(v) for v in value]
    if isinstance(value, str) and value.startswith(("0x", "-0x")):
        return repr(float.fromhex(value))
    return value


def _digest(*arrays) -> str:
    sha = hashlib.sha256()
    for a in arrays:
        sha.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return sha.hexdigest()[:16]
