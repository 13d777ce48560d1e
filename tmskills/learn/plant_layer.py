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

``lag``: a robot that tracks its plan later, or with less bandwidth, than the simulator's
draws its power later and smoother, so ``P(t) = a (h_{d,tau} * P_tcn)(t)``, the network's
power through a causal tracking kernel, a pure delay ``d`` and a first-order lag ``tau``
(:func:`tracking_kernel`); ``(d, tau)`` from a grid (:func:`lag_grid`) by the per-step error
on the K skills, ``a`` their energy ratio at each grid point (so ``d = tau = 0`` is
``scale``, and the energy is the scale's).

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
    "lag": ("p_tcn",),  # the network's power through the tracking kernel (delay_s, tau_s)
}
LAG_FORMS = ("lag",)  # the forms whose P_tcn passes the tracking kernel first
LAG_STEP_S = 0.02  # the grid of the delay and of the lag's time constant: 0, 0.02, ... 1 s
LAG_MAX_S = 1.0  # the FR3's turns lag 0.4-0.5 s (docs/img/fr3_lag.png): twice that is searched
LAG_LIMIT_S = 10.0  # a stored delay or time constant beyond this is no tracking lag: refused
IK_ITERATIONS = 10  # per step, from the previous step's joints: converged to < 1e-4 m on the records
IK_REACH_M = 5e-3  # a pose the IK misses by more is out of the arm's reach: no joint speeds for it


@dataclass(frozen=True)
class PlantLayer:
    """``P = coef . terms``: the form's terms (``FORMS``) and their non-negative coefficients."""

    form: str
    coef: tuple[float, ...]
    skills: tuple[str, ...] = ()
    delay_s: float = 0.0  # the tracking kernel's (LAG_FORMS only)
    tau_s: float = 0.0

    def __post_init__(self):
        if self.form not in FORMS:
            raise UserError(f"plant layer form must be one of {tuple(FORMS)}, got {self.form!r}")
        if len(self.coef) != len(FORMS[self.form]):
            raise UserError(f"plant layer {self.form!r} has {len(FORMS[self.form])} coefficients, got {len(self.coef)}")
        if not all(np.isfinite(c) and c >= 0 for c in self.coef):
            raise UserError(f"plant layer coefficients must be finite and non-negative, got {list(self.coef)}")
        for name in ("delay_s", "tau_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 <= value <= LAG_LIMIT_S):
                raise UserError(f"plant layer {name} must be finite and within 0..{LAG_LIMIT_S:g} s, got {value!r}")
            if value and self.form not in LAG_FORMS:
                raise UserError(f"plant layer {self.form!r} has no tracking kernel ({name} {value:g} given)")

    @property
    def terms(self) -> tuple[str, ...]:
        return FORMS[self.form]

    @property
    def needs_plan(self) -> bool:
        """Whether the layer needs more of the plan than the network's power (IK, speeds)."""
        return self.form not in ("scale", *LAG_FORMS)

    def apply(self, p_tcn: np.ndarray, position_m=None, quat=None, twist=None, time_s=None) -> np.ndarray:
        """The corrected power of one skill (W per step) from the network's ``p_tcn``."""
        if self.form in LAG_FORMS:
            if time_s is None:
                raise UserError(f"the plant layer {self.form!r} needs the skill's sample times")
            p_tcn = tracking_kernel(p_tcn, self.delay_s, self.tau_s, sample_period(time_s))
        if not self.needs_plan:
            return np.asarray(p_tcn, float) * self.coef[0]
        return terms_of(self.form, p_tcn, position_m, quat, twist, time_s) @ np.asarray(self.coef)

    def to_dict(self) -> dict:
        out: dict = {
            "form": self.form,
            "terms": list(self.terms),
            "coef": [float(c) for c in self.coef],
            "skills": list(self.skills),
        }
        if self.form in LAG_FORMS:
            out.update(delay_s=float(self.delay_s), tau_s=float(self.tau_s))
        return out

    @classmethod
    def from_dict(cls, d: dict) -> PlantLayer:
        try:
            return cls(
                str(d["form"]),
                tuple(float(c) for c in d["coef"]),
                tuple(str(s) for s in d.get("skills", ())),
                float(d.get("delay_s", 0.0)),
                float(d.get("tau_s", 0.0)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"checkpoint field plant_layer is malformed ({exc})") from None


def sample_period(time_s) -> float:
    """A skill's sample period (s): the median step of its times (the control period, 0.01 s)."""
    t = np.asarray(time_s, float)
    if len(t) < 2:
        return 1.0  # any period: one sample is its own delay and lag
    dt = float(np.median(np.diff(t)))
    if not (np.isfinite(dt) and dt > 0):
        raise UserError("the plant layer's tracking kernel needs increasing sample times")
    return dt


def tracking_kernel(p: np.ndarray, delay_s: float, tau_s: float, dt_s: float) -> np.ndarray:
    """``p`` through a causal delay ``delay_s`` and a first-order lag ``tau_s`` (unit DC gain).

    The delay shifts by ``round(delay_s / dt_s)`` samples, the first value held before the
    start (the pad is at rest there); the lag is the exact discretisation of ``tau y' = x - y``
    for a signal held over each step, started at ``y_0 = x_0``. Both: shape kept, energy moved
    later in time (what leaves past the end is lost, as the robot's late power is outside the
    record). ``p`` may be (N,) or (M, N) (a row per signal).
    """
    x = np.asarray(p, float)
    n = min(int(round(delay_s / dt_s)), x.shape[-1])
    if n:
        x = np.concatenate([np.repeat(x[..., :1], n, axis=-1), x[..., : x.shape[-1] - n]], axis=-1)
    if tau_s <= 0:
        return x
    return _first_order_lag(x, np.array(np.exp(-dt_s / tau_s)))


def _first_order_lag(x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``y_k = r y_{k-1} + (1 - r) x_k``, ``y_0 = x_0``, along the last axis; ``r`` broadcasts
    against ``x[..., 0]`` (one pole per row: the grid's time constants at once)."""
    y = np.empty(x.shape)
    if x.shape[-1] == 0:
        return y
    y[..., 0] = x[..., 0]
    for k in range(1, x.shape[-1]):
        y[..., k] = r * y[..., k - 1] + (1 - r) * x[..., k]
    return y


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
    :func:`tmskills.learn.evaluate._scaled`'s fitted-scale baseline). ``lag``: :func:`_fit_lag`.
    The other forms: least squares on the per-step energy ``P dt`` with non-negative
    coefficients, each skill's rows divided by its recorded energy (each skill weighs as a
    relative error).
    """
    if form not in FORMS:
        raise UserError(f"plant layer form must be one of {tuple(FORMS)}, got {form!r}")
    if not skills:
        raise UserError("a plant layer needs at least one recorded skill to fit")
    if form in LAG_FORMS:
        for s in skills:
            _check_energy(s)
        return _fit_lag(form, skills)
    rows, target = [], []
    for s in skills:
        dt = np.diff(np.asarray(s["time_s"], float), prepend=s["time_s"][0])
        energy = _check_energy(s)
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


def _check_energy(s: dict) -> float:
    """The skill's recorded energy (J); one line where it drew none."""
    dt = np.diff(np.asarray(s["time_s"], float), prepend=s["time_s"][0])
    energy = float(np.sum(np.asarray(s["power_w"], float) * dt))
    if not np.isfinite(energy) or energy <= 0:
        raise UserError(f"skill {s['skill_id']!r} drew {energy:g} J: a plant layer fits on skills that draw energy")
    return energy


def lag_grid() -> np.ndarray:
    """The delays and time constants searched (s): 0, LAG_STEP_S, ... LAG_MAX_S."""
    return np.round(np.arange(0.0, LAG_MAX_S + LAG_STEP_S / 2, LAG_STEP_S), 10)


def _fit_lag(form: str, skills: list[dict]) -> PlantLayer:
    """``(d, tau)`` on :func:`lag_grid` minimising the K skills' mean working-step MAPE (the
    steps drawing at least :data:`tmskills.learn.metrics.ACTIVE_THRESHOLD_W`, the figure the
    kernel is meant to bring down), ``a`` the energy ratio of the kernel's power at each point
    (a delay moves energy out of the record: the ratio puts it back). Ties go to the smaller
    delay, then the smaller lag (``d = tau = 0`` is ``scale``)."""
    from tmskills.learn.metrics import ACTIVE_THRESHOLD_W

    grid = lag_grid()

    def kernels(s: dict) -> np.ndarray:
        """[delay, tau, N]: the skill's network power through every kernel of the grid."""
        dt_s = sample_period(s["time_s"])
        p = np.asarray(s["p_tcn"], float)
        with np.errstate(divide="ignore"):
            poles = np.where(grid > 0, np.exp(-dt_s / grid), 0.0)  # tau 0: pole 0, no lag
        lagged = _first_order_lag(np.broadcast_to(p, (len(grid), len(p))), poles)
        return np.stack([tracking_kernel(lagged, d, 0.0, dt_s) for d in grid])

    # Two passes, one skill's grid in memory at a time (51 x 51 x N): the energies give a, then
    # the per-step errors at that a.
    true_j, pred_j = 0.0, np.zeros((len(grid), len(grid)))
    for s in skills:
        w = np.diff(np.asarray(s["time_s"], float))
        true_j += float(np.sum(np.asarray(s["power_w"], float)[1:] * w))
        pred_j += np.sum(kernels(s)[..., 1:] * w, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(pred_j > 0, true_j / pred_j, 0.0)
    error = np.zeros_like(a)
    for s in skills:
        y = np.asarray(s["power_w"], float)
        active = np.abs(y) >= ACTIVE_THRESHOLD_W
        if active.any():
            fitted = a[..., None] * kernels(s)[..., active]
            error += np.mean(np.abs(fitted - y[active]) / np.abs(y[active]), axis=-1)
    i, j = np.unravel_index(np.argmin(error), error.shape)  # row-major: the first minimum, smallest d
    if a[i, j] <= 0:
        raise UserError(
            "the plant layer's fit found no positive coefficient: the skills' power and the model's disagree"
        )
    ids = tuple(str(s["skill_id"]) for s in skills)
    return PlantLayer(form, (float(a[i, j]),), ids, float(grid[i]), float(grid[j]))


def _energy_ratio(skills: list[dict]) -> float:
    """sum E_true / sum E_pred (J / J) over the skills; 0 when the network predicts no energy."""
    true = pred = 0.0
    for s in skills:
        dt = np.diff(np.asarray(s["time_s"], float))
        true += float(np.sum(np.asarray(s["power_w"], float)[1:] * dt))
        pred += float(np.sum(np.asarray(s["p_tcn"], float)[1:] * dt))
    return true / pred if pred > 0 else 0.0
