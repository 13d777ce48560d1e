"""A plant layer: the pretrained estimator's power, corrected for a new robot by a few wipes.

A plan-only estimator cannot know the plant it will run on: the simulator's drawn plants move
a plan's energy 1.06 +- 0.05x (joint Coulomb friction alone 0.91-1.25x), franky-sim's FR3
draws 1.18-1.89x (docs/results.md, "Transfer"). The layer maps the network's power
``P_tcn(t)`` of a plan to the new plant's, per step, as a non-negative combination of terms
the plan alone determines::

    P(t) = a P_tcn(t) + sum_j c_j |qdot_j(t)| + b ||xdot_d(t)||

``scale``: ``a`` alone (one factor, the energy level). ``coulomb``: ``a`` and the joint
Coulomb friction's power ``sum_j f_j |qdot_j|``, with ``qdot_j`` the joint speeds of the plan
(its poses through the Panda's IK, step to step; FR3 and Panda share the kinematics).
``speed``: ``a`` and a term in the desired tool speed. The coefficients are fitted by
non-negative least squares on the per-step power of K recorded skills of the new plant
(:func:`fit_layer`; ``scale`` as the ratio of their energies). docs/results.md ("Transfer")
measures which form transfers, on franky-sim and on the simulator's held-out plants.

The layer is stored in the checkpoint (``"plant_layer"``: form, terms, coefficients, the
skills it was fitted on) and applied by :meth:`tmskills.learn.estimator.EnergyEstimator`'s
predictions: evaluate, calibrate, ``franka --model`` and the heat maps use it unchanged. A
checkpoint without one predicts what it always did, to the bit.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from tmskills.errors import UserError

FORMS = {
    "scale": ("p_tcn",),
    "coulomb": ("p_tcn", *(f"qdot_abs_j{j + 1}" for j in range(7))),
    "speed": ("p_tcn", "speed"),
}
IK_ITERATIONS = 10  # per step, from the previous step's joints: converged to < 1e-4 m on the records
IK_REACH_M = 5e-3  # a pose the IK misses by more is out of the arm's reach: no joint speeds for it


@dataclass(frozen=True)
class PlantLayer:
    """``P = coef . terms``: the form's terms (``FORMS``) and their non-negative coefficients."""

    form: str
    coef: tuple[float, ...]
    skills: tuple[str, ...] = ()

    def __post_init__(self):
        if self.form not in FORMS:
            raise UserError(f"plant layer form must be one of {tuple(FORMS)}, got {self.form!r}")
        if len(self.coef) != len(FORMS[self.form]):
            raise UserError(f"plant layer {self.form!r} has {len(FORMS[self.form])} coefficients, got {len(self.coef)}")
        if not all(np.isfinite(c) and c >= 0 for c in self.coef):
            raise UserError(f"plant layer coefficients must be finite and non-negative, got {list(self.coef)}")

    @property
    def terms(self) -> tuple[str, ...]:
        return FORMS[self.form]

    @property
    def needs_plan(self) -> bool:
        """Whether the layer needs more of the plan than the network's power (IK, speeds)."""
        return self.form != "scale"

    def apply(self, p_tcn: np.ndarray, position_m=None, quat=None, twist=None, time_s=None) -> np.ndarray:
        """The corrected power of one skill (W per step) from the network's ``p_tcn``."""
        if not self.needs_plan:
            return np.asarray(p_tcn, float) * self.coef[0]
        return terms_of(self.form, p_tcn, position_m, quat, twist, time_s) @ np.asarray(self.coef)

    def to_dict(self) -> dict:
        return {
            "form": self.form,
            "terms": list(self.terms),
            "coef": [float(c) for c in self.coef],
            "skills": list(self.skills),
        }

    @classmethod
    def from_dict(cls, d: dict) -> PlantLayer:
        try:
            return cls(str(d["form"]), tuple(float(c) for c in d["coef"]), tuple(str(s) for s in d.get("skills", ())))
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"checkpoint field plant_layer is malformed ({exc})") from None


def terms_of(form: str, p_tcn, position_m, quat, twist, time_s) -> np.ndarray:
    """(N, len(FORMS[form])) regressors of one skill, in the order of the form's terms."""
    cols = [np.asarray(p_tcn, float)]
    if form == "coulomb":
        cols += list(np.abs(plan_joint_velocity(position_m, quat, time_s)).T)
    elif form == "speed":
        cols.append(np.linalg.norm(np.asarray(twist, float)[:, :3], axis=1))
    return np.stack(cols, axis=1)


@functools.cache
def _ik_cell():
    from tmskills.cell.scene import build_cell

    return build_cell("planar")  # the surface plays no part in the kinematics


def plan_joint_velocity(position_m, quat, time_s) -> np.ndarray:
    """(N, 7) joint velocities (rad/s) of a planned pad trajectory on the Panda model.

    Row k is ``(q_k - q_{k-1}) / (t_k - t_{k-1})`` (row 0: zero), as the label's row k is the
    period ending at t_k; ``q_0`` is the start pose's IK (:func:`tmskills.cell.ik.solve_ik`),
    each next pose solved from the previous joints (the same compiled damped least squares,
    pulled towards the previous pose: continuous, elbow kept).
    """
    from tmskills import mujoco_c as mjc
    from tmskills.cell import robot
    from tmskills.cell.ik import _damped_least_squares, solve_ik

    cell = _ik_cell()
    model = cell.model
    position_m, quat = np.asarray(position_m, float), np.asarray(quat, float)
    n = len(position_m)
    qs = np.zeros((n, 7))
    if n == 0:
        return qs
    q, _ = solve_ik(cell, position_m[0], quat[0])
    qs[0] = q
    data = mujoco.MjData(model)
    jac, err, rot = np.zeros((6, model.nv)), np.zeros(6), np.zeros(9)
    low, high = robot.Q_MIN + 1e-3, robot.Q_MAX - 1e-3
    # The start pose's IK stops short of its target (its pull towards the home pose): settle it
    # there first, so that step 1's motion is the plan's, not the rest of the start's solve.
    for k in [0] * 5 + list(range(1, n)):
        mujoco.mju_quat2Mat(rot, quat[k])
        q0 = q.copy()
        _damped_least_squares(
            mjc.FUNCTIONS,
            model._address,
            data._address,
            data.qpos,
            data.site_xpos,
            data.site_xmat,
            jac,
            int(cell.tcp_site),
            position_m[k],
            rot.reshape(3, 3),
            q0,
            q,
            low,
            high,
            IK_ITERATIONS,
            1e-6,
            err,
        )
        qs[k] = q
        if k and float(np.linalg.norm(err)) > IK_REACH_M:
            raise UserError(
                f"planned pose {k} ({', '.join(f'{x:.3f}' for x in position_m[k])} m) is out of the "
                f"Panda's reach (IK misses it by {np.linalg.norm(err):.3g} m): the joint-speed terms need "
                f"plans in the robot's base frame; use --adapt scale"
            )
    dt = np.diff(np.asarray(time_s, float))
    out = np.zeros((n, 7))
    out[1:] = np.diff(qs, axis=0) / np.where(dt > 0, dt, np.inf)[:, None]
    return out


def nnls(a: np.ndarray, b: np.ndarray, max_iter: int | None = None) -> np.ndarray:
    """min ||a x - b|| subject to x >= 0 (Lawson and Hanson's active-set method)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = a.shape[1]
    passive, x = np.zeros(n, bool), np.zeros(n)
    w = a.T @ (b - a @ x)
    tol = 1e-12 * max(1.0, float(np.abs(a).max(initial=0.0)) * float(np.abs(b).max(initial=0.0)))
    for _ in range(max_iter or 3 * n):
        if passive.all() or w[~passive].max() <= tol:
            break
        passive[np.flatnonzero(~passive)[np.argmax(w[~passive])]] = True
        while True:
            z = np.zeros(n)
            z[passive] = np.linalg.lstsq(a[:, passive], b, rcond=None)[0]
            if (z[passive] > 0).all():
                x = z
                break
            neg = passive & (z <= 0)
            alpha = np.min(x[neg] / (x[neg] - z[neg]))
            x = x + alpha * (z - x)
            passive &= x > 1e-15
        w = a.T @ (b - a @ x)
    return x


def fit_layer(form: str, skills: list[dict]) -> PlantLayer:
    """Fit ``form`` on recorded skills: each a dict with ``skill_id``, ``p_tcn`` (the network's
    power), ``power_w`` (the label), ``time_s`` and, for the forms beyond ``scale``, the plan's
    ``position_m``, ``quat``, ``twist``.

    ``scale``: ``a = sum E_true / sum E_pred`` over the skills (the energies, as
    :func:`tmskills.learn.evaluate._scaled`'s fitted-scale baseline). The other forms: least
    squares on the per-step energy ``P dt`` with non-negative coefficients, each skill's rows
    divided by its recorded energy (each skill weighs as a relative error).
    """
    if form not in FORMS:
        raise UserError(f"plant layer form must be one of {tuple(FORMS)}, got {form!r}")
    if not skills:
        raise UserError("a plant layer needs at least one recorded skill to fit")
    rows, target = [], []
    for s in skills:
        dt = np.diff(np.asarray(s["time_s"], float), prepend=s["time_s"][0])
        energy = float(np.sum(np.asarray(s["power_w"], float) * dt))
        if not np.isfinite(energy) or energy <= 0:
            raise UserError(f"skill {s['skill_id']!r} drew {energy:g} J: a plant layer fits on skills that draw energy")
        x = terms_of(form, s["p_tcn"], s.get("position_m"), s.get("quat"), s.get("twist"), s["time_s"])
        rows.append(x * (dt / energy)[:, None])
        target.append(np.asarray(s["power_w"], float) * dt / energy)
    scale = form == "scale"
    coef = np.array([_energy_ratio(skills)]) if scale else nnls(np.vstack(rows), np.concatenate(target))
    if coef[0] <= 0 and not coef[1:].any():
        raise UserError(
            "the plant layer's fit found no positive coefficient: the skills' power and the model's disagree"
        )
    return PlantLayer(form, tuple(float(c) for c in coef), tuple(str(s["skill_id"]) for s in skills))


def _energy_ratio(skills: list[dict]) -> float:
    """sum E_true / sum E_pred (J / J) over the skills; 0 when the network predicts no energy."""
    true = pred = 0.0
    for s in skills:
        dt = np.diff(np.asarray(s["time_s"], float))
        true += float(np.sum(np.asarray(s["power_w"], float)[1:] * dt))
        pred += float(np.sum(np.asarray(s["p_tcn"], float)[1:] * dt))
    return true / pred if pred > 0 else 0.0
