"""The power estimator: a sequence encoder, f_d broadcast over time, a 2-layer MLP decoder.

Paper, Sec. "Energy estimation": a TCN maps the desired trajectory (see
:mod:`tmskills.learn.features`) to the power drawn at every control step; the
time-invariant desired force f_d is concatenated to the TCN's output sequence and an MLP
decodes one power value per step. LSTM and GRU encoders with the same inputs, hidden
size and decoder are the baselines.

The paper's TCN in keras-tcn's terms, and here (:class:`ModelConfig`):

=====================  ===========  =======================================================
keras-tcn              value        here
=====================  ===========  =======================================================
nb_filters             64           ``filters``
kernel_size            4            ``kernel_size``
nb_stacks              1            one pass over ``dilations`` (a stack repeats the list)
dilations              [1, 2, 4]    ``dilations``: three residual blocks
padding                'causal'     zero-padding by ``(kernel_size - 1) * dilation``; outputs
                                    past the input's end are dropped (see ``TemporalBlock``)
dropout_rate           0.05         ``dropout`` (``nn.Dropout1d`` = keras SpatialDropout1D)
use_weight_norm        True         ``weight_norm`` on every dilated convolution
activation             'relu'       ReLU after each convolution and after the residual sum
return_sequences       True         the encoder returns (batch, time, filters)
use_skip_connections   (True)       not used: the decoder reads the last block (locuslab/TCN)
=====================  ===========  =======================================================

Receptive field: ``receptive_field(4, (1, 2, 4)) == 43`` steps (0.43 s at 100 Hz).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.parametrizations import weight_norm as _weight_norm

from tmskills.errors import UserError

KINDS = ("tcn", "lstm", "gru")


def receptive_field(kernel_size: int, dilations, convs_per_block: int = 2) -> int:
    """Steps of input history one output sees: each conv adds ``(kernel_size - 1) * d``."""
    return 1 + convs_per_block * (kernel_size - 1) * sum(dilations)


class TemporalBlock(nn.Module):
    """Two dilated causal convolutions (weight norm, ReLU, dropout) plus a residual path.

    Causal without a padded copy of the input: each convolution zero-pads both ends by
    ``(kernel_size - 1) * dilation``, so output ``t`` sees inputs ``t - pad .. t``; the
    outputs past the input's end (the only ones that saw the right-hand padding) are
    dropped after the second convolution. ``weight_norm=False`` builds the plain network
    that :meth:`PowerNet.folded` fills with the normalised weights.
    """

    def __init__(
        self, n_in: int, n_out: int, kernel_size: int, dilation: int, dropout: float, weight_norm: bool = True
    ):
        super().__init__()
        pad = (kernel_size - 1) * dilation
        norm = _weight_norm if weight_norm else (lambda conv: conv)
        self.conv1 = norm(nn.Conv1d(n_in, n_out, kernel_size, dilation=dilation, padding=pad))
        self.conv2 = norm(nn.Conv1d(n_out, n_out, kernel_size, dilation=dilation, padding=pad))
        self.dropout = nn.Dropout1d(dropout)
        self.residual = nn.Conv1d(n_in, n_out, 1) if n_in != n_out else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (batch, channels, time)
        # In-place ReLUs on fresh tensors: the same values and gradients, one pass less over
        # memory each (10 % of a batched prediction's time went to out-of-place ReLUs).
        y = self.dropout(F.relu(self.conv1(x), inplace=True))  # T + pad steps, first T causal
        y = self.dropout(F.relu(self.conv2(y)[:, :, : x.shape[2]]))  # back to T steps
        return F.relu(y + self.residual(x), inplace=True)


class TemporalConvNet(nn.Module):
    """One stack of :class:`TemporalBlock` s, one per dilation; (B, T, F) -> (B, T, filters)."""

    def __init__(
        self, n_inputs: int, filters: int, kernel_size: int, dilations, dropout: float, weight_norm: bool = True
    ):
        super().__init__()
        sizes = [n_inputs] + [filters] * len(dilations)
        self.network = nn.Sequential(
            *[TemporalBlock(sizes[i], filters, kernel_size, d, dropout, weight_norm) for i, d in enumerate(dilations)]
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.network(x.transpose(1, 2)).transpose(1, 2)


class RecurrentEncoder(nn.Module):
    """A one-layer LSTM or GRU returning its hidden state at every step."""

    def __init__(self, kind: str, n_inputs: int, hidden: int):
        super().__init__()
        self.rnn = {"lstm": nn.LSTM, "gru": nn.GRU}[kind](n_inputs, hidden, batch_first=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.rnn(x)[0]


@dataclass
class ModelConfig:
    """Architecture; stored in the checkpoint so the network can be rebuilt without code edits."""

    kind: str = "tcn"
    n_features: int = 12
    n_static: int = 1
    filters: int = 64  # TCN filters, or the LSTM/GRU hidden size
    kernel_size: int = 4
    dilations: tuple = (1, 2, 4)
    dropout: float = 0.05
    decoder_hidden: int = 64


class PowerNet(nn.Module):
    """(features (B, T, F), static (B, S)) -> encoded power (B, T); causal in time."""

    def __init__(self, cfg: ModelConfig, weight_norm: bool = True):
        super().__init__()
        if cfg.kind not in KINDS:
            raise UserError(f"model must be one of {KINDS}, got {cfg.kind!r}")
        self.cfg = cfg
        self.encoder: nn.Module
        if cfg.kind == "tcn":
            self.encoder = TemporalConvNet(
                cfg.n_features, cfg.filters, cfg.kernel_size, cfg.dilations, cfg.dropout, weight_norm
            )
        else:
            self.encoder = RecurrentEncoder(cfg.kind, cfg.n_features, cfg.filters)
        self.decoder = nn.Sequential(
            nn.Linear(cfg.filters + cfg.n_static, cfg.decoder_hidden), nn.ReLU(), nn.Linear(cfg.decoder_hidden, 1)
        )

    @property
    def receptive_field(self) -> int | None:
        """History (steps) an output depends on; None for the recurrent baselines (unbounded)."""
        if self.cfg.kind != "tcn":
            return None
        return receptive_field(self.cfg.kernel_size, self.cfg.dilations)

    def forward(self, features: torch.Tensor, static: torch.Tensor) -> torch.Tensor:
        h = self.encoder(features)
        # The decoder's first layer on [h, static] at every step, without the broadcast copy:
        # its static columns give one bias per skill.
        first, relu, last = self.decoder
        weight, bias = cast(torch.Tensor, first.weight), cast(torch.Tensor, first.bias)
        w_h, w_s = weight[:, : h.shape[2]], weight[:, h.shape[2] :]
        z = F.linear(h, w_h) + F.linear(static, w_s, bias)[:, None, :]
        return last(relu(z)).squeeze(2)

    def folded(self) -> PowerNet:
        """A copy for inference with weight norm folded into plain weights, ``g v / |v|``.

        Same outputs (to float rounding) without recomputing the normalisation on every
        call, and with denormal weights (below 1.2e-38) set to zero, which an x86 CPU
        multiplies many times slower; built fresh rather than by removing the
        parametrisation, which would also strip it from every deep copy of this network
        (they share one parametrised class).
        """
        plain = PowerNet(self.cfg, weight_norm=False)
        weights = {
            name: getattr(self.get_submodule(name.rpartition(".")[0]), name.rpartition(".")[2]).detach().clone()
            for name in plain.state_dict()
        }
        for w in weights.values():
            if w.is_floating_point():
                w[w.abs() < torch.finfo(w.dtype).tiny] = 0.0
        plain.load_state_dict(weights)
        return plain.to(next(self.parameters()).device).eval()
