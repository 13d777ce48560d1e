"""Train the power estimator on a dataset frame: Adam, MAPE, early stopping on validation.

Loss (paper: MAPE on the processed labels). A percentage error of the standardised
label would divide by values near zero, so MAPE is taken on the label before the log,
shifted as the paper shifts it: ``100 * |P_hat + 3 - (P + 3)| / |P + 3|`` (%), the one
definition in :func:`tmskills.learn.metrics.shifted_ape_pct` that the evaluation's ``mape``
reports too. For powers between -0.1 and 0.5 W the denominator stays near 3 W, so 1 % of
MAPE is about 0.03 W of absolute error. ``loss = "mse"`` is the mean squared error of the
encoded (log, standardised) label instead.

Train windows are scored as :mod:`tmskills.learn.windows` explains; validation runs over
whole skills, exactly as :class:`EnergyEstimator` predicts. Outputs in ``out_dir``:
``model.pt`` (rewritten at each new best validation loss), ``history.csv`` and ``loss.png``.
"""

from __future__ import annotations

import copy
import math
import os
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from tmskills.errors import UserError
from tmskills.io import atomic_write
from tmskills.learn.checkpoint import make_checkpoint, save_checkpoint, weights_digest
from tmskills.learn.estimator import EnergyEstimator
from tmskills.learn.features import FEATURES, frame_arrays, static_inputs
from tmskills.learn.metrics import shifted_ape_pct
from tmskills.learn.model import KINDS, ModelConfig, PowerNet, receptive_field
from tmskills.learn.run_folder import TrainingFailed, staged_run
from tmskills.learn.scaling import MIN_SHIFTED_W, POWER_SHIFT_W, Scaler
from tmskills.learn.windows import WindowSet, pad_sequences
from tmskills.limits import CONTROL_PERIOD_S, EPISODE_S, MAX_EPOCHS, check_int, check_range
from tmskills.settings import check_fields, check_table, in_file, read_toml

if TYPE_CHECKING:
    from tmskills.learn.finetune import FinetuneConfig

LOSSES = ("mape", "mse")
DEVICES = ("auto", "cpu", "cuda")
SCHEDULES = ("constant", "cosine")
# The largest value of each whole-number setting: far beyond any useful run, short of one that
# allocates terabytes or never ends (a window of 1e9 steps, 1e9 epochs). No skill is longer
# than the simulator's episode, so neither is a window.
SKILL_STEPS_MAX = round(EPISODE_S / CONTROL_PERIOD_S)
INT_LIMITS = {
    "window": SKILL_STEPS_MAX,
    "stride": SKILL_STEPS_MAX,
    "epochs": MAX_EPOCHS,
    "batch_size": 65_536,
    "patience": MAX_EPOCHS,
    "filters": 4096,
    "kernel_size": 64,
    "decoder_hidden": 4096,
    "threads": 1024,
}
MAX_DILATIONS = 32
TORCH_SEED_MAX = 2**64 - 1  # torch.manual_seed takes an unsigned 64-bit seed
# A validation loss this many times the untrained network's has diverged: no training that
# recovers from there has been seen, and every further epoch is time lost.
DIVERGED_FACTOR = 100.0


@dataclass
class TrainConfig:
    """Every hyper-parameter of a training run (defaults: ``configs/train.toml``'s top level;
    its ``[presets.paper]`` is the paper's recipe)."""

    model: str = "tcn"  # tcn | lstm | gru
    friction_input: bool = False  # mu joins f_d as a time-invariant input
    train_friction: float | None = 0.4  # without friction input, train on this mu only (None: all)
    train_fraction: float = 1.0  # train on this seeded share of the training skills (learning curves)
    window: int = 100  # steps per training window
    stride: int = 10  # steps between window starts
    filters: int = 48  # TCN filters / LSTM, GRU hidden size (the paper: 64)
    kernel_size: int = 4
    dilations: tuple[int, ...] = (1, 2, 4)
    dropout: float = 0.05
    decoder_hidden: int = 64
    loss: str = "mape"  # mape | mse
    lr: float = 2e-3
    lr_schedule: str = "cosine"  # constant | cosine (per step from lr to 0 over all epochs)
    epochs: int = 17
    batch_size: int = 64
    patience: int = 17  # epochs without a better validation loss before stopping
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda
    # torch's CPU threads: part of the recipe, because a reduction's summing order (and so
    # every weight) depends on how many threads share it; a 16-core default would train
    # another model than the published one (runs/tcn with 1 thread: zero-shot 4.64 / 5.15 %
    # instead of 4.04 / 4.81 %, docs/reproducibility.md).
    threads: int = 2

    def __post_init__(self):
        """Refuse, before any data is read, every setting a run could not train with: a value
        of another type than its field's (no coercion: ``"0.001"`` is no rate), then one out of
        range (the upper bounds keep a typo from allocating or running for days)."""
        check_fields(self)
        if self.model not in KINDS:
            raise UserError(f"model must be one of {KINDS}, got {self.model!r}")
        if self.loss not in LOSSES:
            raise UserError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.device not in DEVICES:
            raise UserError(f"device must be one of {DEVICES}, got {self.device!r}")
        if self.device == "cuda" and not torch.cuda.is_available():
            raise UserError("device 'cuda' asked for, but this torch build sees no CUDA GPU; use --device cpu or auto")
        for name, high in INT_LIMITS.items():
            check_int(name, getattr(self, name), 1, high)
        check_int("seed", self.seed, 0, TORCH_SEED_MAX)
        if not 1 <= len(self.dilations) <= MAX_DILATIONS:
            raise UserError(
                f"dilations must be a list of 1 to {MAX_DILATIONS} whole numbers, got {list(self.dilations)!r}"
            )
        self.dilations = tuple(check_int("dilations", d, 1, INT_LIMITS["window"]) for d in self.dilations)
        check_range("dropout", self.dropout, 0.0, 1.0, high_open=True)
        check_range("lr", self.lr, 0.0, 1.0, low_open=True)  # at 0 nothing learns
        if self.train_friction is not None:
            check_range("train_friction", self.train_friction, 0.0, 2.0, low_open=True)
        field = receptive_field(self.kernel_size, self.dilations)
        if self.window <= field - 1:
            raise UserError(
                f"window ({self.window} steps) must exceed the receptive field "
                f"({field} steps) of kernel_size {self.kernel_size} and dilations "
                f"{list(self.dilations)}"
            )
        if self.lr_schedule not in SCHEDULES:
            raise UserError(f"lr_schedule must be one of {SCHEDULES}, got {self.lr_schedule!r}")
        check_range("train_fraction", self.train_fraction, 0.0, 1.0, low_open=True)

    @classmethod
    def load(cls, path=None, preset: str | None = None, **overrides) -> TrainConfig:
        """Defaults, then the TOML file's keys, then its ``[presets.NAME]`` table, then every
        override that is not None."""
        values = {}
        if path is not None:
            values = read_toml(path)
            with in_file(path):  # the file and its preset must be valid on their own
                check_table(values, cls, extra={"presets": dict[str, cls]})  # type: ignore[valid-type]  # a value check_table reads
        presets = values.pop("presets", {})
        if preset is not None:
            if preset not in presets:
                raise UserError(f"no training preset {preset!r}; presets: {sorted(presets)}")
            values.update(presets[preset])
        if path is not None:
            with in_file(path):
                cls(**values)
        values.update({k: v for k, v in overrides.items() if v is not None})
        unknown = sorted(set(values) - {f.name for f in fields(cls)})
        if unknown:
            raise UserError(f"unknown training settings {unknown}")
        return cls(**values)

    def model_config(self) -> ModelConfig:
        return ModelConfig(
            kind=self.model,
            n_features=len(FEATURES),
            n_static=len(static_inputs(self.friction_input)),
            filters=self.filters,
            kernel_size=self.kernel_size,
            dilations=self.dilations,
            dropout=self.dropout,
            decoder_hidden=self.decoder_hidden,
        )


@dataclass
class TrainResult:
    estimator: EnergyEstimator  # with the best validation weights
    history: pd.DataFrame  # epoch, train_loss, val_loss, val_mae_w, time_s
    best_epoch: int
    untrained_val_loss: float = math.nan  # the validation loss before the first step

    @property
    def learned(self) -> bool:
        """Whether the best epoch beat the untrained network on the validation skills (a run
        that did not may still be a few steps on little data; a full one should have)."""
        best = self.history.loc[self.history["epoch"] == self.best_epoch, "val_loss"]
        return bool(len(best)) and float(best.iloc[0]) < self.untrained_val_loss


def step_loss(kind: str, scaler: Scaler, pred: torch.Tensor, label: torch.Tensor):
    """Per-step loss and absolute error (W) between encoded prediction and encoded label."""
    shifted_pred, shifted_true = scaler.decode_shifted(pred), scaler.decode_shifted(label)  # P + 3
    abs_err_w = (shifted_pred - shifted_true).abs()
    if kind == "mape":
        return shifted_ape_pct(shifted_pred, shifted_true), abs_err_w
    return (pred - label) ** 2, abs_err_w


def encode_skills(skills, scaler: Scaler) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(features, static, label) of each skill in the network's scaled spaces."""
    return [
        (
            scaler.features(s.features),
            scaler.static(s.static),
            scaler.encode(s.power_w.astype(np.float64)).astype(np.float32),
        )
        for s in skills
    ]


def training_windows(items, window: int, stride: int, model_config: ModelConfig) -> WindowSet:
    """Sliding windows scored where every output sees real history (:mod:`windows`)."""
    warmup = receptive_field(model_config.kernel_size, model_config.dilations) - 1
    return WindowSet(items, window, stride, warmup)


def lr_schedule(optimizer, cfg: TrainConfig, steps_per_epoch: int):
    """The learning rate per optimiser step: constant, or a cosine from ``lr`` to 0 over all
    epochs (large steps while far from the optimum, small ones to settle in it)."""
    if cfg.lr_schedule == "constant":
        return None
    total = max(1, cfg.epochs * steps_per_epoch)
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))
    )


def train_epoch(model, optimizer, batches, loss: str, scaler: Scaler, device, schedule=None) -> float:
    """One pass over the windows; the mean batch loss (running on a tqdm bar, if given one).

    The caller puts the model's parts into train or eval mode (fine-tuning freezes some);
    ``schedule`` (a torch LR scheduler) steps after every batch.
    """
    total, n = 0.0, 0
    for x, s, y, m in batches:
        x, s, y, m = x.to(device), s.to(device), y.to(device), m.to(device)
        batch_loss = step_loss(loss, scaler, model(x, s), y)[0][m].mean()
        optimizer.zero_grad()
        batch_loss.backward()
        optimizer.step()
        if schedule is not None:
            schedule.step()
        total, n = total + batch_loss.item(), n + 1
        if hasattr(batches, "set_postfix"):
            batches.set_postfix(loss=f"{total / n:.4g}")
    return total / n


@torch.no_grad()
def _validate(model, items, cfg: TrainConfig | FinetuneConfig, scaler: Scaler, device) -> tuple[float, float]:
    """Mean loss and mean absolute error (W) over every step of the whole skills (``cfg``: its
    ``loss`` and ``batch_size``)."""
    model.eval()
    loss_sum = err_sum = count = 0.0
    for start in range(0, len(items), cfg.batch_size):
        chunk = items[start : start + cfg.batch_size]
        x, y, m = pad_sequences([c[0] for c in chunk], [c[2] for c in chunk])
        s = torch.from_numpy(np.stack([c[1] for c in chunk]))
        x, y, m, s = x.to(device), y.to(device), m.to(device), s.to(device)
        loss, err = step_loss(cfg.loss, scaler, model(x, s), y)
        loss_sum += float(loss[m].sum())
        err_sum += float(err[m].sum())
        count += float(m.sum())
    return loss_sum / count, err_sum / count


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _check_finite(skills, split: str) -> None:
    """Refuse NaN or inf in the inputs or labels before training on them, naming the skills,
    and labels the transform ``log(y + 3)`` cannot take (a robot record's start transient can
    dip below -3 W: trained on, the loss turns NaN and the run reports "diverged")."""
    bad = [
        s.skill_id
        for s in skills
        if not (np.isfinite(s.features).all() and np.isfinite(s.static).all() and np.isfinite(s.power_w).all())
    ]
    if bad:
        raise UserError(
            f"{len(bad)} {split} skill(s) hold NaN or inf in their inputs or power "
            f"labels (e.g. {', '.join(bad[:3])}); the dataset is damaged"
        )
    floor_w = MIN_SHIFTED_W - POWER_SHIFT_W
    low = [(s.skill_id, float(s.power_w.min())) for s in skills if s.power_w.min() < floor_w]
    if low:
        worst = min(low, key=lambda item: item[1])
        raise UserError(
            f"{len(low)} {split} skill(s) hold power labels below {floor_w:g} W "
            f"(e.g. {worst[0]}: {worst[1]:.3g} W), where the label transform "
            f"log(y + {POWER_SHIFT_W:g}) is undefined; drop those skills or record them again"
        )


def _check_rows(df: pd.DataFrame) -> None:
    """Rows no selection below would take and none would report (a frame built in Python or
    read with ``verify=False``; ``load_dataset`` refuses them in a shard): a split that is not
    one of train, val, test, zeroshot, or a friction that is NaN or not positive."""
    from tmskills.data.dataset import ROW_SPLITS

    odd = ~df["split"].isin(ROW_SPLITS)
    if odd.any():
        names = sorted(map(str, df.loc[odd, "split"].unique()))
        skills = sorted(map(str, df.loc[odd, "skill_id"].unique()))
        raise UserError(
            f"column split holds {', '.join(map(repr, names))} for {len(skills)} skill(s) "
            f"({', '.join(skills[:3])}{' ...' if len(skills) > 3 else ''}); a split is one "
            f"of {', '.join(ROW_SPLITS)}"
        )
    if "friction" in df.columns:
        mu = df["friction"].to_numpy(float)
        bad = ~(np.isfinite(mu) & (mu > 0))
        if bad.any():
            skills = sorted(map(str, df.loc[bad, "skill_id"].unique()))
            raise UserError(
                f"column friction holds NaN, inf or a value <= 0 for {len(skills)} skill(s) "
                f"({', '.join(skills[:3])}{' ...' if len(skills) > 3 else ''})"
            )


def train(
    df: pd.DataFrame,
    cfg: TrainConfig | None = None,
    out_dir=None,
    manifest_hash: str | None = None,
    progress: bool = True,
    overwrite: bool = False,
    init: EnergyEstimator | None = None,
    init_name: str | None = None,
) -> TrainResult:
    """Fit the estimator on ``df``'s "train" skills, stopping early on its "val" skills.

    Seeds torch's global generator (weights, dropout) and a private one (window order);
    on the CPU every run with the same seed and data gives the same weights. Returns the
    estimator with the best validation weights; "test" and "zeroshot" rows are not read.
    ``out_dir`` must not hold another run unless ``overwrite``, and it is replaced only when
    this run succeeds (:mod:`tmskills.learn.run_folder`). A training that diverges (a
    non-finite loss, or a validation loss :data:`DIVERGED_FACTOR` times the untrained
    network's) stops with a :class:`UserError`; one that ends no better than the untrained
    network says so in :attr:`TrainResult.learned`.

    ``init`` (``--init-from``): start from that estimator's weights and keep its scaler (the
    weights were fitted for its statistics) instead of random weights and statistics of ``df``;
    its network must be the one ``cfg`` describes. ``train_config["init_from"]`` records it
    (``init_name`` and the weights' sha256).
    """
    cfg = cfg or TrainConfig()
    if init is not None:
        _check_init(init, cfg, init_name)
    if out_dir is None:
        return _train(df, cfg, None, manifest_hash, progress, init, init_name)
    with staged_run(out_dir, overwrite) as stage:
        return _train(df, cfg, stage, manifest_hash, progress, init, init_name)


def _check_init(init: EnergyEstimator, cfg: TrainConfig, name: str | None) -> None:
    """The starting model's network must be this run's: the same kind, sizes and inputs."""
    mine, theirs = asdict(cfg.model_config()), asdict(init.model.cfg)
    mine["dilations"], theirs["dilations"] = list(mine["dilations"]), list(theirs["dilations"])
    differ = [f"{k} {theirs.get(k)} (this run: {mine[k]})" for k in mine if mine[k] != theirs.get(k)]
    if differ:
        raise UserError(
            f"--init-from {name or 'the model'}: its network differs in "
            f"{', '.join(differ)}; train with its settings (its train_config) or "
            f"without --init-from"
        )


def _train(
    df: pd.DataFrame,
    cfg: TrainConfig,
    out: Path | None,
    manifest_hash: str | None,
    progress: bool,
    init: EnergyEstimator | None = None,
    init_name: str | None = None,
) -> TrainResult:
    names = static_inputs(cfg.friction_input)
    plain = _plain(cfg)
    if init is not None:
        plain["init_from"] = {"model": init_name, "weights_sha256": weights_digest(init.model.state_dict())}
    if "split" not in df.columns:
        raise UserError("dataset is missing the column 'split'")
    _check_rows(df)
    if not cfg.friction_input and cfg.train_friction is not None and "friction" in df.columns:
        # The paper's inputs carry no friction, so its model is trained at one friction.
        df = df[np.isclose(df["friction"], cfg.train_friction)]
        if df.empty:
            raise UserError(
                f"no skills at friction {cfg.train_friction} to train on; pick "
                f"another --train-friction or use --friction-input"
            )
    train_skills = frame_arrays(df[df["split"] == "train"], names, with_label=True)
    if cfg.train_fraction < 1.0:
        keep = np.random.default_rng(cfg.seed).permutation(len(train_skills))
        train_skills = [train_skills[i] for i in sorted(keep[: max(1, round(cfg.train_fraction * len(train_skills)))])]
    val_skills = frame_arrays(df[df["split"] == "val"], names, with_label=True)
    if not train_skills or not val_skills:
        raise UserError("training needs skills in both the 'train' and the 'val' split")
    _check_finite(train_skills, "train")
    _check_finite(val_skills, "val")
    scaler = (
        init.scaler
        if init is not None
        else Scaler.fit(
            np.concatenate([s.features for s in train_skills]),
            np.concatenate([np.repeat(s.static[None], len(s), 0) for s in train_skills]),
            np.concatenate([s.power_w for s in train_skills]),
        )
    )
    dt_s = float(np.median(np.concatenate([np.diff(s.time_s) for s in train_skills])))
    train_items, val_items = encode_skills(train_skills, scaler), encode_skills(val_skills, scaler)
    windows = training_windows(train_items, cfg.window, cfg.stride, cfg.model_config())

    device = _device(cfg.device)
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # deterministic cuBLAS
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True, warn_only=device.type != "cpu")
    # Training drives some weight-norm directions below float32's normal range (4,513 of the
    # 64-filter TCN's 90,881 weights by epoch 18); an x86 CPU computes with such denormal
    # numbers many times slower: epochs grew from 25 to 70 s, and a forward + backward pass on those
    # weights took 2-8x longer than with denormals flushed to zero, which no float32
    # prediction can tell apart.
    torch.set_flush_denormal(True)
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        torch.manual_seed(cfg.seed)
        shuffle = torch.Generator().manual_seed(cfg.seed)
        model_cfg = cfg.model_config()
        model = PowerNet(model_cfg).to(device)
        if init is not None:
            model.load_state_dict(init.model.state_dict())
        optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        schedule = lr_schedule(optimizer, cfg, math.ceil(len(windows) / cfg.batch_size))
        history, best = [], (math.inf, 0, copy.deepcopy(model.state_dict()))
        untrained = _validate(model, val_items, cfg, scaler, device)[0]  # what learning must beat
        t0 = time.perf_counter()
        for epoch in range(1, cfg.epochs + 1):
            bar = tqdm(
                windows.batches(cfg.batch_size, shuffle),
                total=math.ceil(len(windows) / cfg.batch_size),
                desc=f"epoch {epoch}/{cfg.epochs}",
                disable=not progress,
                leave=False,
            )
            model.train()
            train_loss = train_epoch(model, optimizer, bar, cfg.loss, scaler, device, schedule)
            val_loss, val_mae_w = _validate(model, val_items, cfg, scaler, device)
            if not (math.isfinite(train_loss) and math.isfinite(val_loss) and val_loss <= DIVERGED_FACTOR * untrained):
                raise TrainingFailed(
                    f"training diverged at epoch {epoch} (train loss {train_loss:.4g}, "
                    f"validation loss {val_loss:.4g}, untrained {untrained:.4g}); "
                    f"lower --lr",
                    keep=best[0] < untrained,
                )
            history.append(
                {
                    "epoch": epoch,
                    "train_loss": train_loss,
                    "val_loss": val_loss,
                    "val_mae_w": val_mae_w,
                    "time_s": time.perf_counter() - t0,
                }
            )
            if progress:
                tqdm.write(f"epoch {epoch}: train {train_loss:.4g}  val {val_loss:.4g}  val MAE {val_mae_w:.4g} W")
            if val_loss < best[0]:
                best = (val_loss, epoch, copy.deepcopy(model.state_dict()))
                if out is not None:
                    save_checkpoint(
                        out / "model.pt", make_checkpoint(model_cfg, best[2], scaler, names, dt_s, manifest_hash, plain)
                    )
            if out is not None:
                write_history(out, pd.DataFrame(history), cfg.loss)
            if epoch - best[1] >= cfg.patience:
                break
    finally:
        torch.use_deterministic_algorithms(was_deterministic)
        torch.set_flush_denormal(False)  # torch's default
        torch.set_num_threads(threads)
    model.load_state_dict(best[2])
    info = {"manifest_hash": manifest_hash, "train_config": plain}
    return TrainResult(EnergyEstimator(model, scaler, names, dt_s, info), pd.DataFrame(history), best[1], untrained)


def _plain(cfg: TrainConfig) -> dict:
    d = asdict(cfg)
    d["dilations"] = list(d["dilations"])
    return d


def write_history(out_dir, history: pd.DataFrame, loss: str = "mape") -> None:
    """``history.csv`` and ``loss.png`` (train and validation loss per epoch), atomically."""
    out_dir = Path(out_dir)
    atomic_write(out_dir / "history.csv", lambda tmp: history.to_csv(tmp, index=False))
    plot_loss_curves({"": history}, out_dir / "loss.png", loss)


def plot_loss_curves(histories: dict, path, loss: str = "mape") -> Path:
    """Train (dashed when several runs share the axes) and validation loss per epoch of each
    run in ``histories`` ({name: history frame}; one unnamed run: "train", "validation")."""
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    fig = Figure(figsize=(5, 3.2) if len(histories) == 1 else (6, 3.4), layout="constrained")
    ax = fig.subplots()
    for i, (name, history) in enumerate(histories.items()):
        prefix = f"{name}: " if name else ""
        ax.plot(
            history["epoch"],
            history["train_loss"],
            color=f"C{2 * i if name else 0}",
            **({"ls": "--", "lw": 1} if name else {"marker": "o"}),
            label=f"{prefix}train",
        )
        ax.plot(
            history["epoch"],
            history["val_loss"],
            color=f"C{2 * i if name else 1}",
            marker="o",
            **({"ms": 3} if name else {}),  # type: ignore[arg-type]  # matplotlib's own keyword
            label=f"{prefix}validation",
        )
    ax.set(xlabel="epoch", ylabel={"mape": "MAPE of P + 3 (%)"}.get(loss, f"{loss} (encoded label)"), yscale="log")
    ax.legend(fontsize=7 if len(histories) > 1 else None)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    return Path(path)
