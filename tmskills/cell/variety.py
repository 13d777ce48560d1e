"""Robot and tool dynamics drawn per skill: the plant varies within its published uncertainty.

:func:`draw_dynamics` draws a :class:`Dynamics` from a generator (the collector seeds it by
the skill); :meth:`Dynamics.apply` writes it into a compiled cell's model, always from the
nominal values (:func:`nominal_of`), so the result depends on the draw alone, never on what
ran before in the same process. The ranges and where they come from (``docs/physics.md``,
"Randomised dynamics"; numbers from Gaz et al. 2019, franka_description and MuJoCo
Menagerie as restated in the shared Panda facts sheet):

* **Joint Coulomb friction** (``frictionloss``, N m), per joint, uniform in
  [0.8 min, 1.2 max] of the published figures: Gaz's classical and one-step identifications
  (f_c), the half span of Gaz's sigmoid model, and franka_description's uniform 0.2 N m.
* **Joint viscous friction** (``damping``, N m s/rad), per joint, log-uniform in
  [0.5 min, 2 max] of Gaz's two identifications (f_v; J6's negative CLS value left out).
* **Armature** (reflected rotor inertia, kg m^2), per joint, log-uniform in [0.05, 0.2]:
  Franka publishes none; 0.1 is Menagerie's modelling choice, taken a factor 2 either way.
* **Link masses and inertias**, a factor per link, uniform in [0.85, 1.15], applied to the
  mass and the inertia together (a density change: the body stays physically consistent; the
  centre of mass stays). The published sets disagree far more per link (Gaz vs
  franka_description: m1 4.97 vs 2.79 kg) but their totals agree within ~10 % (16.1, 13.8 for
  links 1-7; 17.8 kg quoted for the whole arm), and Gaz's is the identified, feasible set.
* **Tool mass** (the holder, kg): 0.73 +- 0.05. The two published hand masses (with fingers)
  are 0.76 and 0.71 kg. The controller compensates the nominal tool load, so the difference
  is an F/T **bias**: ``(m - 0.73) g`` along gravity, up to +-0.49 N (with the tool pointing
  down, the pad presses that much harder than the reading the force loop holds at f_d).
* **F/T noise** (N, std of white noise on the normal force the controller reads, per 1 ms
  tick): uniform in [0, 0.2] (assumed; a wrist sensor's resolution is of order 0.05 N).
* **Pad spring and damper**: stiffness log-uniform in [1000, 4000] N/m, damping in
  [10, 40] N s/m (our own sprung felt pad, nominal 2000 N/m and 20 N s/m; assumed).

The controller's model is the plant's (MuJoCo's gravity and Coriolis compensation and mass
matrix of the drawn model), as a Panda's controller gets its own model from libfranka; only
the tool load it compensates stays nominal (the bias above).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from tmskills.cell import robot, tool

# Published per-joint friction figures (panda-facts 5a, 5b, 5c).
COULOMB_CLS = (0.2450, 0.1523, 0.1827, 0.3591, 0.2669, 0.1658, 0.2109)
COULOMB_OSI = (0.2549, 0.1413, 0.1879, 0.3625, 0.2728, 0.1529, 0.2097)
COULOMB_SIGMOID_HALF_SPAN = (0.2731, 0.4361, 0.3203, 0.6397, 0.4195, 0.1515, 0.2824)
COULOMB_FDESC = 0.2
VISCOUS_CLS = (0.0665, 0.1987, 0.0399, 0.2257, 0.1023, None, 0.0638)  # J6's is negative
VISCOUS_OSI = tuple(float(v) for v in robot.JOINT_VISCOUS)

COULOMB_RANGE_N_M = tuple(
    (0.8 * min(a, b, c, COULOMB_FDESC), 1.2 * max(a, b, c, COULOMB_FDESC))
    for a, b, c in zip(COULOMB_CLS, COULOMB_OSI, COULOMB_SIGMOID_HALF_SPAN)
)
VISCOUS_RANGE_N_M_S = tuple(
    (0.5 * min(v for v in (a, b) if v is not None), 2.0 * max(v for v in (a, b) if v is not None))
    for a, b in zip(VISCOUS_CLS, VISCOUS_OSI)
)
ARMATURE_RANGE = (0.05, 0.2)
LINK_SCALE_RANGE = (0.85, 1.15)
TOOL_MASS_RANGE_KG = (tool.HOLDER_MASS_KG - 0.05, tool.HOLDER_MASS_KG + 0.05)
FT_NOISE_RANGE_N = (0.0, 0.2)
PAD_STIFFNESS_RANGE_N_M = (1000.0, 4000.0)
PAD_DAMPING_RANGE_N_S_M = (10.0, 40.0)
GRAVITY_M_S2 = 9.81
DYNAMICS_CHOICES = ("none", "published")  # a collection config's ``dynamics``


@dataclass(frozen=True)
class Dynamics:
    """One plant: the values :meth:`apply` writes (SI units; per-joint tuples, joint1..7)."""

    joint_frictionloss_n_m: tuple[float, ...]
    joint_damping_n_m_s: tuple[float, ...]
    armature_kg_m2: tuple[float, ...]
    link_scale: tuple[float, ...]  # mass and inertia of link1..7, times nominal
    tool_mass_kg: float  # the holder (the pad's 50 g apart)
    ft_noise_n: float
    pad_stiffness_n_m: float
    pad_damping_n_s_m: float

    @property
    def ft_bias_n(self) -> float:
        """The load the controller does not compensate (N, along gravity): its F/T bias."""
        return (self.tool_mass_kg - tool.HOLDER_MASS_KG) * GRAVITY_M_S2

    def to_dict(self) -> dict:
        """The draws as the dataset records them (rounded to 6 significant digits), bias included."""

        def r(v):
            return [float(f"{x:.6g}") for x in v] if isinstance(v, tuple) else float(f"{v:.6g}")

        return {**{k: r(v) for k, v in asdict(self).items()}, "ft_bias_n": r(self.ft_bias_n)}

    def apply(self, model: mujoco.MjModel, nominal: dict) -> None:
        """Write this plant into ``model`` (a cell's), starting from its ``nominal`` values.

        The derived constants (subtree masses, the solver's inverse weights) are recomputed
        (``mj_setConst``); the controller keeps the tool load it was built with.
        """
        for key, values in nominal.items():
            getattr(model, key)[:] = values
        dofs = np.arange(7)
        model.dof_frictionloss[dofs] = self.joint_frictionloss_n_m
        model.dof_damping[dofs] = self.joint_damping_n_m_s
        model.dof_armature[dofs] = self.armature_kg_m2
        for i, scale in enumerate(self.link_scale):
            body = model.body(f"link{i + 1}").id
            model.body_mass[body] *= scale
            model.body_inertia[body] *= scale
        holder = model.body("tool").id
        ratio = self.tool_mass_kg / model.body_mass[holder]
        model.body_mass[holder] = self.tool_mass_kg
        model.body_inertia[holder] *= ratio
        pad = model.joint("pad_spring")
        model.jnt_stiffness[pad.id] = self.pad_stiffness_n_m
        model.dof_damping[model.jnt_dofadr[pad.id]] = self.pad_damping_n_s_m
        mujoco.mj_setConst(model, mujoco.MjData(model))


# The model fields apply() writes: saved once, restored before each draw (what mj_setConst
# derives from them it derives again).
_FIELDS = ("dof_frictionloss", "dof_damping", "dof_armature", "body_mass", "body_inertia", "jnt_stiffness")


def nominal_of(model: mujoco.MjModel) -> dict:
    """A copy of the fields :meth:`Dynamics.apply` changes, as compiled."""
    return {key: getattr(model, key).copy() for key in _FIELDS}


def draw_dynamics(rng: np.random.Generator) -> Dynamics:
    """One plant drawn from the ranges of the module docstring."""

    def log_uniform(lo, hi):
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    return Dynamics(
        joint_frictionloss_n_m=tuple(float(rng.uniform(lo, hi)) for lo, hi in COULOMB_RANGE_N_M),
        joint_damping_n_m_s=tuple(log_uniform(lo, hi) for lo, hi in VISCOUS_RANGE_N_M_S),
        armature_kg_m2=tuple(log_uniform(*ARMATURE_RANGE) for _ in range(7)),
        link_scale=tuple(float(rng.uniform(*LINK_SCALE_RANGE)) for _ in range(7)),
        tool_mass_kg=float(rng.uniform(*TOOL_MASS_RANGE_KG)),
        ft_noise_n=float(rng.uniform(*FT_NOISE_RANGE_N)),
        pad_stiffness_n_m=log_uniform(*PAD_STIFFNESS_RANGE_N_M),
        pad_damping_n_s_m=float(rng.uniform(*PAD_DAMPING_RANGE_N_S_M)),
    )


def ranges() -> dict[str, tuple]:
    """Every range a draw respects (for checks and the docs)."""
    return {
        "joint_frictionloss_n_m": COULOMB_RANGE_N_M,
        "joint_damping_n_m_s": VISCOUS_RANGE_N_M_S,
        "armature_kg_m2": (ARMATURE_RANGE,) * 7,
        "link_scale": (LINK_SCALE_RANGE,) * 7,
        "tool_mass_kg": TOOL_MASS_RANGE_KG,
        "ft_noise_n": FT_NOISE_RANGE_N,
        "pad_stiffness_n_m": PAD_STIFFNESS_RANGE_N_M,
        "pad_damping_n_s_m": PAD_DAMPING_RANGE_N_S_M,
    }
