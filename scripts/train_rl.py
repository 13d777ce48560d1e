"""Train Stable-Baselines3 agents on the tmskills tasks and compare them with scripted baselines.

For each task (``dirt``: ``tmskills/WipeDirt-v1``; ``tank``: ``tmskills/TankSchedule-v1``) and
each seed: train PPO (``MlpPolicy``, SB3's default hyperparameters; SAC with ``--algos ppo
sac``) on ``--workers`` environments stepped in one pool of this process
(:func:`tmskills.envs.pool.pool_vec_env`; ``--threads``: a thread per lane of envs,
``--processes``: in SubprocVecEnv workers; the same results, slower: docs/benchmarks.md),
with SB3's progress bar; then evaluate, on the same held-out episodes per seed, the random
policy, the zero action, the scripted baselines (dirt: a planned zigzag and the area planner on
the dirt map; tank: the scalar budgets 0.03 J / 200 J / the expert's estimate, and the learned
TCN schedule if ``--estimator`` names a trained run) and the trained agents (their mode action
and a sampled one); with ``--randomise`` also PPO trained on the dirt task with per-episode
friction, F/T noise, clean band, surface pose (±2 mm, ±1°) and latency (0-20 ms), evaluated
with and without them. Tank evaluation draws from a held-out skill catalogue
(``catalogue_seed=1``; training uses catalogue 0).

Writes to ``--out`` (default ``runs/rl``): ``results.md`` (the tables, mean ± std over seeds),
``results.json`` (every per-seed figure), ``curves_<task>.png`` (training return against
environment steps, per seed and mean, with the baselines' evaluated returns), the models
(``<task>/<algo>_seed<N>.zip``) and the per-episode training log (``<task>/<algo>_seed<N>.csv``).
``--update-readme`` also copies the curves to ``docs/img/`` and puts the tables into
``docs/rl.md`` between the ``rl-results`` markers.

    pip install -e ".[rl]"
    python scripts/train_rl.py [--quick] [--tasks dirt tank] [--algos ppo] [--seeds 0 1 2]
        [--dirt-steps N] [--tank-steps N] [--eval-episodes N] [--workers 2] [--processes]
        [--randomise]
        [--estimator runs/tcn] [--out runs/rl] [--update-readme]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # env workers step physics only: one thread each

import gymnasium as gym
import numpy as np

import tmskills  # noqa: F401  (registers the environments)
from tmskills import docs_blocks, reproduce_tables
from tmskills.area.dirt_policy import DirtPlanPolicy
from tmskills.io import atomic_write, atomic_write_bytes, atomic_write_json
from tmskills.tasks.policies import (
    BudgetPolicy,
    ConstantPolicy,
    ModelPolicy,
    RandomPolicy,
    SchedulePolicy,
    ZigzagPolicy,
    run_episode,
)

ROOT = Path(__file__).resolve().parents[1]
RESULTS_PAGE = ROOT / "docs" / "rl.md"  # --update-readme writes between its markers
RESULTS_BLOCK = "rl-results"  # a generated block (tmskills.docs_blocks): its begin marker carries the stamp
RESULTS_BEGIN, RESULTS_END = f"<!-- gen:{RESULTS_BLOCK}:begin", f"<!-- gen:{RESULTS_BLOCK}:end -->"
EVAL_SEED_BASE = 100_000  # evaluation episodes: seeds EVAL_SEED_BASE + 1000 * seed + i
DROPOFF_SHARE = 0.25  # of the tank task's evaluation episodes (the catalogue's share)


@dataclass
class Task:
    name: str
    env_id: str
    steps: int  # training steps per seed (make rl's budget)
    quick_steps: int
    train_kwargs: dict = field(default_factory=dict)
    eval_kwargs: dict = field(default_factory=dict)
    randomised_kwargs: dict = field(default_factory=dict)  # --randomise: train (and evaluate) on these
    monitor_keys: tuple = ()


TASKS = {
    "dirt": Task(
        "dirt",
        "tmskills/WipeDirt-v1",
        steps=120_000,
        quick_steps=4_096,
        randomised_kwargs={
            "friction_range": (0.2, 0.8),
            "ft_noise_range_n": (0.0, 0.5),
            "clean_band_jitter_n": 1.0,
            "surface_shift_range_m": (-0.002, 0.002),
            "surface_tilt_range_deg": (-1.0, 1.0),
            "latency_range_steps": (0, 2),
        },
        monitor_keys=("cleaned_fraction", "cleaned_cm2", "energy_total", "is_success"),
    ),
    "tank": Task(
        "tank",
        "tmskills/TankSchedule-v1",
        steps=250_000,
        quick_steps=4_096,
        eval_kwargs={"catalogue_seed": 1},
        monitor_keys=("is_success", "held_energy_mean", "hit_board", "dropoff"),
    ),
}


# --------------------------------------------------------------------------- policies
def baselines(task: Task, env, estimator) -> list:
    space = env.action_space
    common = [RandomPolicy(space, seed=0), ConstantPolicy.zero(space)]
    if task.name == "dirt":
        return common + [ZigzagPolicy(), DirtPlanPolicy()]
    out = common + [
        BudgetPolicy("budget 0.03 J", 0.03),
        BudgetPolicy("budget 200 J", 200.0),
        BudgetPolicy("budget expert", "expert"),
    ]
    if estimator is not None:
        out.append(SchedulePolicy(estimator.predict_power, name="TCN schedule"))
    return out


def load_estimator(run: str | None):
    if run is None:
        return None, "no --estimator given: the TCN schedule baseline is skipped"
    from tmskills.errors import UserError
    from tmskills.learn.checkpoint import model_file
    from tmskills.learn.estimator import EnergyEstimator

    try:
        path = model_file(run)
    except UserError as exc:
        return None, f"{exc}: the TCN schedule baseline is skipped"
    return EnergyEstimator.load(path), f"TCN schedule from {path}"


# --------------------------------------------------------------------------- evaluation
def episode_metrics(task: Task, result: dict) -> dict:
    info = result["last_info"]
    row = {"return": result["return"], "steps": result["steps"]}
    row.update({k: v for k, v in result["terms"].items()})
    if task.name == "dirt":
        row.update(
            cleaned_fraction=info["cleaned_fraction"],
            cleaned_cm2=info["cleaned_cm2"],
            energy_j=info["energy_total"],
            success=float(info["is_success"]),
        )
    else:
        row.update(
            dropoff=bool(info["dropoff"]),
            success=float(info["is_success"]),
            hit=float(info["hit_board"]),
            held_j=info["held_energy_mean"],
            surface=info["surface"],
        )
    return row


def eval_options(task: Task, env, seed: int, episodes: int) -> list[dict | None]:
    """Reset options of the evaluation episodes of ``seed``: none for the dirt task (the seed
    draws the episode); for the tank task a stratified draw from the held-out catalogue, a
    quarter of it drop-off skills, so every seed meets the edge the same number of times."""
    if task.name != "tank":
        return [None] * episodes
    tank = env.unwrapped
    rng = np.random.default_rng(EVAL_SEED_BASE + seed)
    order = rng.permutation(tank.n_skills)
    drops = [int(i) for i in order if tank.entry(int(i)).dropoff]
    plain = [int(i) for i in order if not tank.entry(int(i)).dropoff]
    n_drop = max(1, round(episodes * DROPOFF_SHARE))
    chosen = drops[:n_drop] + plain[: episodes - n_drop]
    return [{"skill_index": i} for i in chosen]


def evaluate(task: Task, env, policy, seed: int, episodes: int) -> dict:
    """Mean figures of ``policy`` over the evaluation episodes of ``seed``."""
    rows = [
        episode_metrics(task, run_episode(env, policy, EVAL_SEED_BASE + 1000 * seed + i, options))
        for i, options in enumerate(eval_options(task, env, seed, episodes))
    ]
    out = {"return": float(np.mean([r["return"] for r in rows])), "episodes": len(rows)}
    if task.name == "dirt":
        cleaned = np.array([r["cleaned_cm2"] for r in rows])
        energy = np.array([r["energy_j"] for r in rows])
        out.update(
            cleaned_fraction=float(np.mean([r["cleaned_fraction"] for r in rows])),
            cleaned_cm2=float(cleaned.mean()),
            energy_j=float(energy.mean()),
            j_per_cm2=float(energy.sum() / max(cleaned.sum(), 1e-9)),
            success=float(np.mean([r["success"] for r in rows])),
        )
    else:
        plain = [r for r in rows if not r["dropoff"]]
        drops = [r for r in rows if r["dropoff"]]
        out.update(
            completed=float(np.mean([r["success"] for r in plain])) if plain else None,
            hits=int(sum(r["hit"] for r in drops)),
            dropoffs=len(drops),
            held_j=float(np.mean([r["held_j"] for r in rows])),
            reward_track=float(np.mean([r["reward_track"] for r in rows])),
            reward_energy=float(np.mean([r["reward_energy"] for r in rows])),
        )
    return out


# --------------------------------------------------------------------------- training
class _Factory:
    """Picklable env factory (SubprocVecEnv workers rebuild the env from it)."""

    def __init__(self, env_id: str, kwargs: dict):
        self.env_id, self.kwargs = env_id, kwargs

    def __call__(self):
        import tmskills  # noqa: F401, F811  (a spawned worker registers the ids)

        return gym.make(self.env_id, **self.kwargs)


def train(
    task: Task,
    algo: str,
    seed: int,
    steps: int,
    workers: int,
    out: Path,
    progress: bool,
    backend: str = "pool",
    env_kwargs: dict | None = None,
    tag: str = "",
    reuse: bool = True,
) -> tuple[object, list[dict], float]:
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    from tmskills.envs.pool import pool_vec_env
    from tmskills.envs.vector import thread_vec_env

    cls = {"ppo": PPO, "sac": SAC}[algo]
    stem = out / task.name / f"{algo}{tag}_seed{seed}"
    kwargs = task.train_kwargs if env_kwargs is None else env_kwargs
    done = finished_training(stem, task.env_id, kwargs, steps) if reuse else None
    if done is not None:
        print(f"[{task.name}] {stem.name}: reusing the finished training in {stem}.zip", flush=True)
        return cls.load(f"{stem}.zip", device="cpu"), _read_curve(f"{stem}.csv"), done["wall_s"]
    torch.set_num_threads(1)  # a 64 x 64 MLP: one thread is fastest, and leaves a core free
    factories = [_Factory(task.env_id, kwargs)] * workers
    if workers == 1:
        venv = DummyVecEnv(factories)
    else:
        make = {"pool": pool_vec_env, "threads": thread_vec_env, "processes": SubprocVecEnv}[backend]
        venv = make(factories)
    venv = VecMonitor(venv, info_keywords=task.monitor_keys)
    curve: list[dict] = []

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    row = {
                        "step": int(self.num_timesteps),
                        "return": float(info["episode"]["r"]),
                        "length": int(info["episode"]["l"]),
                    }
                    row.update({k: float(info[k]) for k in task.monitor_keys if k in info})
                    curve.append(row)
            return True

    model = cls("MlpPolicy", venv, seed=seed, device="cpu", verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=Curve(), progress_bar=progress)
    wall = time.perf_counter() - t0
    venv.close()
    stem.parent.mkdir(parents=True, exist_ok=True)
    # The model and its log first, the record that they are finished last (all atomic): an
    # interrupted run leaves no record, and a rerun trains that seed again.
    buffer = io.BytesIO()
    model.save(buffer)
    atomic_write_bytes(f"{stem}.zip", buffer.getvalue())
    atomic_write(f"{stem}.csv", lambda path: _write_curve(path, curve))
    atomic_write_json(
        f"{stem}.json", {"env_id": task.env_id, "env_kwargs": _jsonable(kwargs), "steps": steps, "wall_s": wall}
    )
    return model, curve, wall


def _jsonable(kwargs: dict) -> dict:
    return json.loads(json.dumps(kwargs, default=list))


def finished_training(stem: Path, env_id: str, env_kwargs: dict, steps: int) -> dict | None:
    """The record of a finished training of the same task, settings and budget at ``stem``,
    or None (absent, or made with other settings: trained again)."""
    try:
        done = json.loads(Path(f"{stem}.json").read_text())
    except (OSError, ValueError):
        return None
    same = (
        done.get("env_id") == env_id and done.get("env_kwargs") == _jsonable(env_kwargs) and done.get("steps") == steps
    )
    return done if same and Path(f"{stem}.zip").is_file() and Path(f"{stem}.csv").is_file() else None


def _read_curve(path: str) -> list[dict]:
    lines = Path(path).read_text().splitlines()
    if not lines:
        return []
    keys = lines[0].split(",")
    ints = {"step", "length"}
    return [
        {k: (int(v) if k in ints else float(v)) for k, v in zip(keys, line.split(",")) if v != ""} for line in lines[1:]
    ]


def _write_curve(path: Path, curve: list[dict]) -> None:
    if not curve:
        path.write_text("")
        return
    keys = list(curve[0])
    lines = [",".join(keys)] + [",".join(str(r.get(k, "")) for k in keys) for r in curve]
    path.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- reporting
def mean_std(values) -> tuple[float, float] | None:
    v = [x for x in values if x is not None]
    return (float(np.mean(v)), float(np.std(v))) if v else None


def fmt(ms, digits=1, pct=False, sci=False) -> str:
    if ms is None:
        return "–"
    m, s = ms
    if pct:
        return f"{100 * m:.0f} ± {100 * s:.0f} %"
    if sci:
        return f"{m:.3g} ± {s:.2g}"
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def table(task: Task, results: dict) -> str:
    """Markdown table: one row per policy, mean ± std over the seeds' evaluation means."""
    lines = []
    if task.name == "dirt":
        lines += [
            "| policy | return | cleaned (of the dirt) | cleaned cm² | energy (J) | J per cm² cleaned "
            "| success (≥ 95 %) | training wall (min/seed) |",
            "|---|---|---|---|---|---|---|---|",
        ]
    else:
        lines += [
            "| policy | return | completed (non-drop-off) | board hits / drop-off episodes "
            "| held energy (J, mean) | tracking reward | energy reward | training wall (min/seed) |",
            "|---|---|---|---|---|---|---|---|",
        ]
    for name, per_seed in results["policies"].items():
        ev = per_seed["eval"]
        g = lambda k, ev=ev: mean_std([e[k] for e in ev])  # noqa: E731
        wall = mean_std([w / 60 for w in per_seed.get("train_wall_s", [])]) if per_seed.get("train_wall_s") else None
        if task.name == "dirt":
            lines.append(
                f"| {name} | {fmt(g('return'))} | {fmt(g('cleaned_fraction'), pct=True)} | "
                f"{fmt(g('cleaned_cm2'))} | {fmt(g('energy_j'), 2)} | {fmt(g('j_per_cm2'), 3)} | "
                f"{fmt(g('success'), pct=True)} | {fmt(wall) if wall else '–'} |"
            )
        else:
            hits = sum(e["hits"] for e in ev)
            drops = sum(e["dropoffs"] for e in ev)
            lines.append(
                f"| {name} | {fmt(g('return'))} | {fmt(g('completed'), pct=True)} | "
                f"{hits} / {drops} | {fmt(g('held_j'), sci=True)} | {fmt(g('reward_track'))} | "
                f"{fmt(g('reward_energy'), sci=True)} | {fmt(wall) if wall else '–'} |"
            )
    return "\n".join(lines)


def smoothed(curve: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(steps, returns) of one seed's training episodes, as a running mean over 1/25 of them
    (only where the window is full: zero padding would bend both ends down)."""
    x = np.array([r["step"] for r in curve], float)
    y = np.array([r["return"] for r in curve], float)
    window = max(1, len(y) // 25)
    return x[window - 1 :], np.convolve(y, np.ones(window) / window, mode="valid")


def plot_curves(task: Task, results: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), dpi=110)
    ax = fig.subplots()
    colours = {"ppo": "tab:blue", "sac": "tab:purple"}
    for algo, curves in results["curves"].items():
        seeds = [smoothed(curve) for curve in curves if curve]
        for i, (x, y) in enumerate(seeds):
            ax.plot(
                x,
                y,
                color=colours.get(algo, "k"),
                alpha=0.35,
                lw=1,
                label=f"{algo.upper()} (per seed)" if i == 0 else None,
            )
        if seeds:  # the mean where every seed has a value
            grid = np.linspace(max(x[0] for x, _ in seeds), min(x[-1] for x, _ in seeds), 60)
            mean = np.mean([np.interp(grid, x, y) for x, y in seeds], axis=0)
            ax.plot(
                grid, mean, color=colours.get(algo, "k"), lw=2, label=f"{algo.upper()} (mean of {len(seeds)} seeds)"
            )
    styles = ["--", ":", "-.", (0, (5, 1)), (0, (1, 3)), (0, (3, 1, 1, 1))]
    k = 0
    for name, per_seed in results["policies"].items():
        if per_seed.get("train_wall_s"):
            continue
        m = np.mean([e["return"] for e in per_seed["eval"]])
        if task.name == "tank" and m < -500:
            continue  # the 200 J budget's -9,000 would flatten the plot; it is in the table
        ax.axhline(m, color="0.3", ls=styles[k % len(styles)], lw=1, label=f"{name} (evaluated)")
        k += 1
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return (training episodes)")
    ax.set_title(task.env_id)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def update_results_page(
    markdown: str, images: list[Path], page: Path = RESULTS_PAGE, stamp: dict | None = None
) -> None:
    """Replace the block between the page's markers by the tables and the curves, which are
    copied to ``img/`` beside the page (the links are relative to it); ``stamp``: the block's
    provenance (:func:`tmskills.reproduce_tables.provenance` of the estimator; without one, the
    code's commit and label-sources hash)."""
    text = page.read_text()
    if RESULTS_BEGIN not in text or RESULTS_END not in text:
        raise SystemExit(f"{page} has no {RESULTS_BEGIN} ... {RESULTS_END} block")
    (page.parent / "img").mkdir(parents=True, exist_ok=True)
    for img in images:
        shutil.copy(img, page.parent / "img" / f"rl_{img.name}")
    pictures = "\n".join(f"![{i.stem}](img/rl_{i.name})" for i in images)
    if stamp is None:
        stamp = {"commit": docs_blocks.commit(ROOT), "labels": docs_blocks.label_sources_hash(ROOT)}
    docs_blocks.write_block(page, RESULTS_BLOCK, markdown + "\n" + pictures, stamp)


def results_stamp(estimator: str | None) -> dict:
    """The provenance of the tables: the TCN schedule's model and the dataset it was trained on."""
    if estimator is None:
        return reproduce_tables.provenance(ROOT, data=None, model=None)
    return reproduce_tables.provenance(ROOT, model=str(Path(estimator).resolve()))


# --------------------------------------------------------------------------- main
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["dirt", "tank"], choices=sorted(TASKS))
    p.add_argument("--algos", nargs="+", default=["ppo"], choices=["ppo", "sac"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--dirt-steps", type=int, default=None, help="training steps per seed (dirt)")
    p.add_argument("--tank-steps", type=int, default=None, help="training steps per seed (tank)")
    p.add_argument("--eval-episodes", type=int, default=None, help="per seed and policy (20)")
    p.add_argument(
        "--workers", type=int, default=2, help="environments stepped side by side (1: one, in the main thread)"
    )
    p.add_argument(
        "--randomise",
        action="store_true",
        help="also train on the randomised dirt task (friction, F/T noise, clean band, "
        "surface pose, latency) "
        "and evaluate that agent on the plain and the randomised task",
    )
    p.add_argument(
        "--randomised-seeds",
        nargs="+",
        type=int,
        default=None,
        help="with --randomise: the seeds of the randomised agent (default: --seeds)",
    )
    stepping = p.add_mutually_exclusive_group()
    stepping.add_argument(
        "--pool",
        dest="backend",
        action="store_const",
        const="pool",
        default="pool",
        help="step the --workers environments in one pool of this process, one call a vector step (the default)",
    )
    stepping.add_argument(
        "--threads",
        dest="backend",
        action="store_const",
        const="threads",
        help="step them in threads of this process (ThreadVectorEnv's lanes)",
    )
    stepping.add_argument(
        "--processes",
        dest="backend",
        action="store_const",
        const="processes",
        help="step them in SubprocVecEnv worker processes instead",
    )
    p.add_argument("--estimator", default=None, help="trained estimator run for the TCN schedule")
    p.add_argument("--out", default="runs/rl")
    p.add_argument("--quick", action="store_true", help="a smoke run: one seed, 4k steps, 4 episodes")
    p.add_argument("--no-progress", action="store_true", help="no SB3 progress bar")
    p.add_argument(
        "--retrain",
        action="store_true",
        help="train every seed again (default: reuse a finished training of the same "
        "settings in --out, so an interrupted run carries on where it stopped)",
    )
    p.add_argument("--update-readme", action="store_true", help="write the tables and curves into docs/rl.md")
    args = p.parse_args()
    try:
        import stable_baselines3
    except ImportError:
        raise SystemExit("Stable-Baselines3 is not installed: pip install -e '.[rl]'") from None
    if args.quick:
        args.seeds = args.seeds[:1] if args.seeds == [0, 1, 2] else args.seeds
        args.eval_episodes = args.eval_episodes or 4
    episodes = args.eval_episodes or 20
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    estimator, note = load_estimator(args.estimator)
    print(note, flush=True)
    t_all = time.perf_counter()
    report = {
        "config": {
            **vars(args),
            "machine": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "python": sys.version.split()[0],
            "stable_baselines3": stable_baselines3.__version__,
            "estimator_note": note,
        },
        "tasks": {},
    }
    sections, images = [], []
    for name in args.tasks:
        task = TASKS[name]
        steps = {"dirt": args.dirt_steps, "tank": args.tank_steps}[name] or (
            task.quick_steps if args.quick else task.steps
        )
        eval_env = gym.make(task.env_id, **task.eval_kwargs)
        results = {"steps_per_seed": steps, "policies": {}, "curves": {}}
        t_task = time.perf_counter()
        for policy in baselines(task, eval_env, estimator):
            t0 = time.perf_counter()
            results["policies"][policy.name] = {
                "eval": [evaluate(task, eval_env, policy, s, episodes) for s in args.seeds]
            }
            mean_return = np.mean([e["return"] for e in results["policies"][policy.name]["eval"]])
            print(f"[{name}] {policy.name}: return {mean_return:.2f} ({time.perf_counter() - t0:.0f} s)", flush=True)
        for algo in args.algos:
            evals, samples, walls, curves = [], [], [], []
            for seed in args.seeds:
                print(f"[{name}] training {algo.upper()} seed {seed} for {steps:,} steps", flush=True)
                model, curve, wall = train(
                    task,
                    algo,
                    seed,
                    steps,
                    args.workers,
                    out,
                    progress=not args.no_progress,
                    backend=args.backend,
                    reuse=not args.retrain,
                )
                evals.append(evaluate(task, eval_env, ModelPolicy(model, algo.upper()), seed, episodes))
                model.set_random_seed(seed)  # the sampled actions are reproducible too
                samples.append(
                    evaluate(task, eval_env, ModelPolicy(model, algo.upper(), deterministic=False), seed, episodes)
                )
                walls.append(wall)
                curves.append(curve)
                print(
                    f"[{name}] {algo.upper()} seed {seed}: {wall / 60:.1f} min, "
                    f"{steps / wall:.0f} steps/s, evaluated return {evals[-1]['return']:.2f} "
                    f"(sampled actions {samples[-1]['return']:.2f})",
                    flush=True,
                )
            budget = f"{steps // 1000}k" if steps >= 1000 else f"{steps}"
            results["policies"][f"{algo.upper()} ({budget} steps), mode action"] = {
                "eval": evals,
                "train_wall_s": walls,
            }
            results["policies"][f"{algo.upper()} ({budget} steps), sampled action"] = {
                "eval": samples,
                "train_wall_s": walls,
            }
            results["curves"][algo] = curves
            if args.randomise and task.randomised_kwargs:
                randomised_env = gym.make(task.env_id, **{**task.eval_kwargs, **task.randomised_kwargs})
                on_plain, on_random, walls = [], [], []
                seeds = args.randomised_seeds or args.seeds
                for seed in seeds:
                    print(f"[{name}] training {algo.upper()} seed {seed} on the randomised task", flush=True)
                    model, _, wall = train(
                        task,
                        algo,
                        seed,
                        steps,
                        args.workers,
                        out,
                        progress=not args.no_progress,
                        backend=args.backend,
                        env_kwargs={**task.train_kwargs, **task.randomised_kwargs},
                        tag="_randomised",
                        reuse=not args.retrain,
                    )
                    policy = ModelPolicy(model, algo.upper())
                    on_plain.append(evaluate(task, eval_env, policy, seed, episodes))
                    on_random.append(evaluate(task, randomised_env, policy, seed, episodes))
                    walls.append(wall)
                count = "" if seeds == args.seeds else f", {len(seeds)} seed{'s' * (len(seeds) > 1)}"
                label = f"{algo.upper()} trained randomised ({budget} steps{count}), mode action"
                results["policies"][f"{label}, on the plain task"] = {"eval": on_plain, "train_wall_s": walls}
                results["policies"][f"{label}, on the randomised task"] = {"eval": on_random, "train_wall_s": walls}
                randomised_env.close()
        eval_env.close()
        results["wall_s"] = time.perf_counter() - t_task
        curve_path = out / f"curves_{name}.png"
        plot_curves(task, results, curve_path)
        images.append(curve_path)
        md = table(task, results)
        sections.append(
            f"**{task.env_id}** ({len(args.seeds)} seeds × {episodes} evaluation episodes; "
            f"{steps:,} training steps per seed; task wall time "
            f"{results['wall_s'] / 60:.1f} min)\n\n{md}\n"
        )
        print("\n" + md + "\n", flush=True)
        report["tasks"][name] = {k: v for k, v in results.items() if k != "curves"}
        report["tasks"][name]["curves"] = {a: [c[-50:] for c in cs] for a, cs in results["curves"].items()}
    total = time.perf_counter() - t_all
    report["wall_s"] = total
    footer = (
        f"Measured with `python scripts/train_rl.py {' '.join(sys.argv[1:])}` on "
        f"{os.cpu_count()} CPUs ({report['config']['machine']}), Stable-Baselines3 "
        f"{stable_baselines3.__version__}: {total / 60:.1f} min in all. {note}."
    )
    markdown = "\n".join(sections) + "\n" + footer + "\n"
    (out / "results.md").write_text(markdown)
    (out / "results.json").write_text(json.dumps(report, indent=1, default=str))
    print(footer)
    print(f"wrote {out / 'results.md'}, {out / 'results.json'}, " + ", ".join(str(i) for i in images))
    if args.update_readme:
        update_results_page(markdown, images, stamp=results_stamp(args.estimator))
        print(f"updated {RESULTS_PAGE}")


if __name__ == "__main__":
    main()
