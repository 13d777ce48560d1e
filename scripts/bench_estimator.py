"""Benchmark: how many planned skills per second the energy estimator can budget on the CPU.

Times ``EnergyEstimator.predict_energy`` (features, normalisation, one forward pass per
batch, energy integration) on 10-second skills (1000 steps at 100 Hz) with an untrained
network of the training config's architecture (``configs/train.toml``: the default recipe,
or ``--preset paper``): the weights do not change the cost.
  skills_per_s    -- whole skills budgeted per wall second (target >= 1000, float32)
  steps_per_s     -- control steps predicted per wall second
  ms_per_batch    -- wall time of one batch

    python scripts/bench_estimator.py [--model tcn|lstm|gru] [--preset paper] [--filters N]
                                      [--skills 1024] [--batch-size 32]
                                      [--precision float32|bfloat16] [--threads N] [--json]
    python scripts/bench_estimator.py --bf16-error runs/tcn --data data/default

The second form measures what bfloat16 costs in accuracy instead: the largest and the mean
|P_bf16 - P_f32| (mW) of a trained model over every test and zero-shot step of a dataset.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from tmskills.commands.train import DEFAULT_CONFIG
from tmskills.learn import EnergyEstimator
from tmskills.learn.features import FEATURES
from tmskills.learn.model import PowerNet
from tmskills.learn.scaling import Scaler
from tmskills.learn.train import TrainConfig
from tmskills.skill import Skill


def make_skills(n: int, steps: int, seed: int = 0) -> list[Skill]:
    """Circles of random size and speed on a table: the shape of a planned wipe."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 0.01
    skills = []
    for _ in range(n):
        r, w = rng.uniform(0.02, 0.08), rng.uniform(0.5, 2.0)
        pos = np.stack([r * np.cos(w * t), r * np.sin(w * t), np.full(steps, 0.1)], axis=1)
        vel = np.stack([-r * w * np.sin(w * t), r * w * np.cos(w * t), np.zeros(steps)], axis=1)
        skills.append(
            Skill(
                t,
                pos,
                np.tile([0.0, 1.0, 0.0, 0.0], (steps, 1)),
                np.concatenate([vel, np.zeros((steps, 3))], axis=1),
                rng.uniform(2, 10),
            )
        )
    return skills


def bench(
    model: str,
    n_skills: int,
    steps: int,
    batch_size: int,
    precision: str,
    repeats: int,
    preset: str | None = None,
    filters: int | None = None,
) -> dict:
    torch.manual_seed(0)
    scaler = Scaler([0.0] * len(FEATURES), [1.0] * len(FEATURES), [5.0], [2.0], 1.1, 0.05)
    cfg = TrainConfig.load(DEFAULT_CONFIG, preset=preset, model=model, friction_input=False, filters=filters)
    estimator = EnergyEstimator(PowerNet(cfg.model_config()), scaler, ("f_d_n",), precision=precision)
    skills = make_skills(n_skills, steps)
    estimator.predict_energy(skills[:batch_size], batch_size)  # warm-up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        estimator.predict_energy(skills, batch_size)
        best = min(best, time.perf_counter() - t0)
    return {
        "model": model,
        "filters": cfg.filters,
        "preset": preset or "default",
        "precision": precision,
        "skills": n_skills,
        "steps": steps,
        "batch_size": batch_size,
        "threads": torch.get_num_threads(),
        "skills_per_s": n_skills / best,
        "steps_per_s": n_skills * steps / best,
        "ms_per_batch": 1000 * best / int(np.ceil(n_skills / batch_size)),
    }


def bf16_error(run: str, data: str) -> dict:
    """Max and mean |bf16 - float32| power (mW) of a trained model over test + zero-shot steps."""
    from tmskills.data import load_dataset

    frame = load_dataset(data, splits=["test", "zeroshot"])
    exact = EnergyEstimator.load(f"{run}/model.pt").predict_power_frame(frame).to_numpy()
    fast = EnergyEstimator.load(f"{run}/model.pt", precision="bfloat16").predict_power_frame(frame).to_numpy()
    gap_mw = 1000 * np.abs(fast - exact)
    return {"model": run, "steps": int(len(frame)), "max_mw": float(gap_mw.max()), "mean_mw": float(gap_mw.mean())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="tcn", choices=("tcn", "lstm", "gru"))
    p.add_argument("--preset", help="a preset of configs/train.toml (e.g. paper); default: the default recipe")
    p.add_argument("--filters", type=int, help="override the config's TCN filters / RNN hidden size")
    p.add_argument("--skills", type=int, default=1024, help="skills per measurement")
    p.add_argument("--steps", type=int, default=1000, help="steps per skill (1000 = 10 s)")
    p.add_argument("--batch-size", type=int, default=32, help="skills per forward pass")
    p.add_argument("--precision", default="float32", choices=("float32", "bfloat16"))
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--repeats", type=int, default=3, help="measurements; the fastest counts")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--bf16-error", metavar="RUN", help="a trained run: measure bf16's power error instead")
    p.add_argument("--data", default="data/default", help="with --bf16-error: the dataset")
    args = p.parse_args()
    if args.bf16_error:
        r = bf16_error(args.bf16_error, args.data)
        print(
            json.dumps(r)
            if args.json
            else f"{r['model']}: bfloat16 within {r['max_mw']:.1f} mW (mean {r['mean_mw']:.2f} mW) "
            f"of float32 over {r['steps']:,} test and zero-shot steps"
        )
        return
    if args.threads:
        torch.set_num_threads(args.threads)
    r = bench(
        args.model, args.skills, args.steps, args.batch_size, args.precision, args.repeats, args.preset, args.filters
    )
    r["machine"] = platform.processor() or platform.machine()
    if args.json:
        print(json.dumps(r))
        return
    print(
        f"{r['model']} ({r['filters']} filters, {r['preset']}) {r['precision']}, {r['threads']} threads, "
        f"batches of {r['batch_size']} skills x {r['steps']} steps"
    )
    print(f"  skills/s  {r['skills_per_s']:>12,.0f}   (target >= 1,000)")
    print(f"  steps/s   {r['steps_per_s']:>12,.0f}")
    print(f"  ms/batch  {r['ms_per_batch']:>12.1f}")


if __name__ == "__main__":
    main()
