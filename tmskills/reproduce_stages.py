"""The stages of ``make reproduce``: every published figure, in dependency order.

Each stage runs what the Makefile's target runs (``make collect``, ``make train``, the runs of
``make train-baselines``, ``make evaluate`` with all of them, ``make safety``'s two commands,
the area scenarios, ``make rl``, the benchmark's control-loop table, the pictures); the
``docs-*`` stages write the generated docs blocks from those stages' result files
(:mod:`tmskills.reproduce_tables`). What a stage's skipping keys on:

- **configs**: the TOML files it reads (``configs/collect.toml``, ``configs/train.toml``);
- **upstream outputs**: the digests of what the stages before it wrote (the dataset's manifest,
  the models' weights, the calibration, the result files);
- **sources**: the code that decides its outputs. Collection: :data:`LABEL_SOURCES` (cell,
  control, skills, the recording) and the dataset's writer, not the CLI or the backends (a
  dataset is the same whatever the backend or worker count). Training: the learning code but
  evaluation. Evaluation: the metrics, evaluation and fine-tuning. Safety, area and RL: the
  physics, the schedule and their own code. Docs stages: the table writers;
- **commands**: its own argument lists.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

from tmskills.docs_blocks import LABEL_SOURCES
from tmskills.reproduce import Output, Stage
from tmskills.reproduce_tables import PICTURES

T, PY = "{tmskills}", "{python}"
DATA = "data/default"
PAPER_DATA = "data/paper"  # `tmskills collect --preset paper`: the curved panel and the boxes only
HELDOUT_CONFIG, HELDOUT_DATA = "configs/collect_heldout_surfaces.toml", "data/heldout_surfaces"
IMG = "docs/img"
LEARN = (
    "tmskills/learn/model.py",
    "tmskills/learn/train.py",
    "tmskills/learn/windows.py",
    "tmskills/learn/features.py",
    "tmskills/learn/scaling.py",
    "tmskills/learn/checkpoint.py",
    "tmskills/learn/estimator.py",
    "tmskills/commands/train.py",
)
EVALUATE = (
    "tmskills/learn/evaluate.py",
    "tmskills/learn/metrics.py",
    "tmskills/learn/finetune.py",
    "tmskills/learn/breakdown.py",
    "tmskills/commands/evaluate.py",
)
RUNTIME = (*LABEL_SOURCES, "envs", "tmskills/morph", "tmskills/learn/estimator.py", "tmskills/learn/features.py")
TABLES = ("tmskills/reproduce_tables.py", "tmskills/docs_blocks.py")


# --------------------------------------------------------------------------- adoption


def adopt_dataset(
    root: Path, config: str = "configs/collect.toml", data: str = DATA, preset: str | None = None
) -> str | None:
    """Why ``data`` may be adopted: complete, and its manifest's config hash is the config's now."""
    from tmskills.data import load_config, manifest_of
    from tmskills.errors import UserError

    try:
        manifest = manifest_of(Path(root) / data)
        wanted = load_config(Path(root) / config, preset=preset).data_hash()
    except (UserError, OSError):
        return None
    if manifest.get("complete") and manifest.get("config_hash") == wanted:
        return f"{data}/manifest.json records the config hash of {config} ({wanted}) and is complete"
    return None


def _train_args(command: tuple[str, ...]) -> argparse.Namespace:
    from tmskills.commands import train

    parser = argparse.ArgumentParser(add_help=False)
    train.add_arguments(parser)
    return parser.parse_args(list(command[2:]))  # past "{tmskills} train"


def adopt_model(command: tuple[str, ...]):
    """An adoption check for a training stage: the run's checkpoint records the digest of the
    dataset there now and the very training settings ``command`` gives."""

    def check(root: Path) -> str | None:
        from tmskills.commands.train import config_from_args
        from tmskills.data import manifest_of
        from tmskills.errors import UserError
        from tmskills.learn.checkpoint import load_checkpoint, model_file
        from tmskills.learn.train import _plain

        args = _train_args(command)
        try:
            ckpt = load_checkpoint(model_file(Path(root) / args.out))
            manifest = json.dumps(manifest_of(Path(root) / args.data), sort_keys=True).encode()
            with _in(root):
                wanted = _plain(config_from_args(args))
        except (UserError, OSError):
            return None
        recorded = dict(ckpt.get("train_config") or {})
        if ckpt.get("manifest_hash") != hashlib.sha256(manifest).hexdigest():
            return None
        if recorded != wanted:
            return None
        return f"{args.out}/model.pt records the digest of {args.data} and the training settings of its command"

    return check


class _in:
    """Run with the working directory at ``root`` (a config path in the args is relative to it)."""

    def __init__(self, root):
        self.root = Path(root)

    def __enter__(self):
        import os

        self.old = os.getcwd()
        os.chdir(self.root)

    def __exit__(self, *exc):
        import os

        os.chdir(self.old)


# --------------------------------------------------------------------------- stages


COLLECTED_BY = {DATA: "collect", PAPER_DATA: "collect-paper"}  # a training's dataset -> its stage


def _collect(name: str, data: str, *flags: str, help: str, config: str = "configs/collect.toml", preset=None) -> Stage:
    """A collection stage: its dataset adopted where the manifest records the config's hash."""
    return Stage(
        name,
        help,
        commands=((T, "collect", *flags, "--resume"),),
        outputs=(Output(data, "dataset"),),
        configs=(config,),
        sources=(*LABEL_SOURCES, "tmskills/data/collect.py", "tmskills/data/dataset.py"),
        adopt=lambda root: adopt_dataset(root, config=config, data=data, preset=preset),
        label_sources=True,
    )


def _train(name: str, out: str, *flags: str, help: str, data: str = DATA) -> Stage:
    command = (T, "train", "--data", data, *flags, "--out", out, "--overwrite")
    return Stage(
        name,
        help,
        commands=(command,),
        outputs=(Output(out, "model"),),
        after=(COLLECTED_BY[data],),
        configs=("configs/train.toml",),
        sources=LEARN,
        adopt=adopt_model(command),
    )


def _publish(name: str):
    def publish(root: Path) -> dict:
        from tmskills import reproduce_tables

        return getattr(reproduce_tables, f"publish_{name}")(root)

    return publish


BASELINES = ("runs/tcn_paper", "runs/tcn_paper_half", "runs/tcn_f64", "runs/tcn_curved", "runs/lstm", "runs/gru")
OPTIONAL_RUNS = (*(f"train-{Path(b).name}" for b in BASELINES), "train-tcn_mu")


def _evaluate(available: set) -> tuple[str, ...]:
    """make evaluate's command with the baselines and the friction-input model that exist (as the
    Makefile's wildcard does): a run missing in this pipeline run is left out, and its rows with it."""
    baselines = [b for b in BASELINES if f"train-{Path(b).name}" in available]
    command = [T, "evaluate", "--model", "runs/tcn", "--data", DATA, "--finetune", "10"]
    command += ["--baselines", *baselines] if baselines else []
    command += ["--friction-model", "runs/tcn_mu"] if "train-tcn_mu" in available else []
    return tuple(command)


def _pictures(available: set) -> tuple[tuple[str, ...], ...]:
    """The loss curves (the paper preset's beside the default's where it was trained) and the error breakdowns."""
    runs = ["runs/tcn"] + (["runs/tcn_paper"] if "train-tcn_paper" in available else [])
    breakdown = (PY, "scripts/error_breakdown.py", "--model", "runs/tcn", "--data", DATA, "--split")
    return (
        (PY, "scripts/plot_loss.py", *runs, "--out", "docs/img/loss_default.png"),
        (*breakdown, "test", "--out", "docs/img/breakdown_curved_test.png"),
        (*breakdown, "zeroshot", "--surface", "planar", "--out", "docs/img/breakdown_planar_zeroshot.png"),
        (
            *breakdown,
            "zeroshot",
            "--surface",
            "planar_hfield",
            "--out",
            "docs/img/breakdown_planar_hfield_zeroshot.png",
        ),
    )


STAGES: list[Stage] = [
    # The default model's chain first, the baselines' trainings after it: a run cut short leaves
    # rows of the results tables to add, never the default's pages half regenerated.
    _collect("collect", DATA, help="the default dataset (make collect)"),
    _collect(
        "collect-paper",
        PAPER_DATA,
        "--preset",
        "paper",
        help="the paper's dataset: the curved panel and the boxes only (make collect-paper)",
        preset="paper",
    ),
    _collect(
        "collect-heldout",
        HELDOUT_DATA,
        "--config",
        HELDOUT_CONFIG,
        help="the held-out surfaces on the nominal plant: ridges, unseen seeds, two boxes (docs/results.md, transfer)",
        config=HELDOUT_CONFIG,
    ),
    _train("train", "runs/tcn", "--model", "tcn", help="the default model (make train)"),
    _train(
        "train-tcn_curved",
        "runs/tcn_curved",
        "--model",
        "tcn",
        "--epochs",
        "30",
        "--patience",
        "30",
        help="the default recipe on the paper's data, 30 epochs (the previous default)",
        data=PAPER_DATA,
    ),
    Stage(
        "evaluate-heldout",
        "the default and the curved-only model on the held-out surfaces (docs/results.md, transfer)",
        commands=(
            (
                T,
                "evaluate",
                "--model",
                "runs/tcn",
                "--data",
                HELDOUT_DATA,
                "--baselines",
                "runs/tcn_curved",
                "--no-plots",
                "--out",
                "runs/tcn/eval_heldout",
            ),
        ),
        outputs=(Output("runs/tcn/eval_heldout/results.json"),),
        after=("collect-heldout", "train", "train-tcn_curved"),
        sources=EVALUATE,
    ),
    Stage(
        "calibrate",
        "the calibrated margin, stored in runs/tcn/model.pt (make safety, first command)",
        commands=((T, "calibrate", "--model", "runs/tcn", "--data", DATA),),
        outputs=(Output("runs/tcn", "calibration"),),
        after=("collect", "train"),
        sources=("tmskills/morph/calibration.py", "tmskills/commands/calibrate.py", "tmskills/learn/estimator.py"),
    ),
    Stage(
        "safety",
        "the safety experiments (make safety, second command)",
        commands=((T, "safety", "--model", "runs/tcn", "--data", DATA, "--json"),),
        outputs=(Output("runs/tcn/safety/results.json"),),
        after=("collect", "train", "calibrate"),
        sources=(*RUNTIME, "tmskills/commands/safety.py"),
    ),
    Stage(
        "area",
        "the area scenarios (docs/area.md)",
        commands=((PY, "scripts/area_scenarios.py", "--model", "runs/tcn", "--out", "runs/area", "--plot"),),
        outputs=(Output("runs/area/area_scenarios.json"),),
        after=("train", "calibrate"),
        sources=(*RUNTIME, "tmskills/area", "scripts/area_scenarios.py"),
    ),
    Stage(
        "rl",
        "PPO on both tasks, 3 seeds, against the baselines (make rl RL_ARGS=--update-readme): docs/rl.md",
        commands=(
            (
                PY,
                "scripts/train_rl.py",
                "--estimator",
                "runs/tcn",
                "--randomise",
                "--out",
                "runs/rl",
                "--no-progress",
                "--update-readme",
            ),
        ),
        outputs=(Output("runs/rl/results.json"), Output("docs/rl.md#rl-results", "block")),
        after=("train",),
        sources=(*RUNTIME, "tmskills/tasks", "tmskills/area/dirt_policy.py", "scripts/train_rl.py"),
    ),
    Stage(
        "heatmap",
        "the energy heat map over the curved panel (docs/results.md)",
        commands=(
            (T, "heatmap", "--model", "runs/tcn", "--surface", "curved", "--out", "runs/heatmap/heatmap_curved.png"),
        ),
        outputs=(Output("runs/heatmap/heatmap_curved.png"),),
        after=("train",),
        sources=(*LABEL_SOURCES, "tmskills/learn/heatmap.py", "tmskills/commands/heatmap.py"),
    ),
    Stage(
        "plans",
        "one example plan per pattern on the curved scan (the README's pictures)",
        commands=((PY, "scripts/plot_patterns.py", "--out", "docs/img"),),
        outputs=tuple(Output(f"docs/img/plan_{p}.png") for p in ("line", "zigzag", "spiral", "random")),
        sources=("tmskills/skills", "tmskills/cell", "scripts/plot_patterns.py"),
    ),
    Stage(
        "bench",
        "the control-loop speed table (make bench's first command; a quiet machine's figures)",
        commands=((PY, "scripts/bench_env.py", "--surface", "all", "--json"),),
        outputs=(Output("runs/bench/control_loop.json"),),
        sources=(*LABEL_SOURCES, "envs", "scripts/bench_env.py"),
        stdout="runs/bench/control_loop.json",
    ),
    _train(
        "train-tcn_paper", "runs/tcn_paper", "--preset", "paper", help="the paper's recipe on its data", data=PAPER_DATA
    ),
    _train(
        "train-tcn_paper_half",
        "runs/tcn_paper_half",
        "--preset",
        "paper",
        "--train-fraction",
        "0.5",
        help="the ablation's first row: the paper's recipe on half its training skills",
        data=PAPER_DATA,
    ),
    _train(
        "train-tcn_mu",
        "runs/tcn_mu",
        "--model",
        "tcn",
        "--friction-input",
        "--epochs",
        "9",
        "--patience",
        "9",
        help="the friction-input model (trained on all three frictions)",
    ),
    _train("train-lstm", "runs/lstm", "--model", "lstm", "--filters", "64", help="the LSTM baseline (hidden 64)"),
    _train("train-gru", "runs/gru", "--model", "gru", "--filters", "64", help="the GRU baseline (hidden 64)"),
    _train(
        "train-tcn_f64",
        "runs/tcn_f64",
        "--model",
        "tcn",
        "--filters",
        "64",
        "--epochs",
        "30",
        "--patience",
        "30",
        help="the ablation's 64-filter row (runs/tcn_curved at 64 filters)",
        data=PAPER_DATA,
    ),
    Stage(
        "evaluate",
        "Table 1, Table 2, friction transfer, fine-tuning, with every baseline trained (make evaluate)",
        commands=(_evaluate(set(OPTIONAL_RUNS)),),
        build=lambda available: (_evaluate(available),),
        outputs=(Output("runs/tcn/results.json"), Output("runs/tcn/results.csv")),
        after=("collect", "train"),
        optional=OPTIONAL_RUNS,
        sources=EVALUATE,
    ),
    Stage(
        "pictures",
        "the docs' pictures of the default model: loss curves, error breakdowns",
        commands=_pictures({"train-tcn_paper"}),
        build=_pictures,
        outputs=(
            Output("docs/img/loss_default.png"),
            Output("docs/img/breakdown_curved_test.png"),
            Output("docs/img/breakdown_planar_zeroshot.png"),
            Output("docs/img/breakdown_planar_hfield_zeroshot.png"),
        ),
        after=("collect", "train"),
        optional=("train-tcn_paper",),
        sources=("scripts/plot_loss.py", "scripts/error_breakdown.py", "tmskills/learn/breakdown.py"),
    ),
    Stage(
        "docs-pictures",
        "the docs' copies of the pictures evaluate, safety and the area scenarios drew",
        outputs=tuple(Output(dst) for dst in PICTURES),
        after=("evaluate", "safety", "area", "heatmap"),
        sources=TABLES,
        publish=_publish("pictures"),
    ),
    Stage(
        "docs-results",
        "docs/results.md's tables and the README's Table 1, from runs/tcn/results.json",
        outputs=tuple(
            Output(f"docs/results.md#{b}", "block")
            for b in ("results-table1", "results-table2", "results-friction", "results-ablation")
        )
        + (Output("README.md#readme-table1", "block"),),
        after=("collect", "train", "evaluate"),
        sources=TABLES,
        publish=_publish("results"),
    ),
    Stage(
        "docs-transfer",
        "docs/results.md's transfer table, from the two evaluations' results.json",
        outputs=(Output("docs/results.md#results-transfer", "block"),),
        after=("collect", "train", "evaluate", "evaluate-heldout"),
        sources=TABLES,
        publish=_publish("transfer"),
    ),
    Stage(
        "docs-safety",
        "docs/safety.md's tables, from runs/tcn/safety/results.json",
        outputs=tuple(
            Output(f"docs/safety.md#{b}", "block")
            for b in (
                "safety-tracking",
                "safety-contact-loss",
                "safety-scenarios",
                "safety-ordinary",
                "safety-robustness",
            )
        ),
        after=("collect", "train", "calibrate", "safety"),
        sources=TABLES,
        publish=_publish("safety"),
    ),
    Stage(
        "docs-area",
        "docs/area.md's scenario tables, from runs/area/area_scenarios.json",
        outputs=(Output("docs/area.md#area-scenarios", "block"),),
        after=("collect", "train", "area"),
        sources=(*TABLES, "scripts/area_scenarios.py"),
        publish=_publish("area"),
    ),
    Stage(
        "docs-bench",
        "docs/benchmarks.md's control-loop table, from runs/bench/control_loop.json",
        outputs=(Output("docs/benchmarks.md#bench-control-loop", "block"),),
        after=("bench",),
        sources=TABLES,
        publish=_publish("bench"),
    ),
]
