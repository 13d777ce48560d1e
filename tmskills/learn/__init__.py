"""Learned energy budgets: a TCN predicts the power trajectory of a planned skill.

``features`` (what the network sees) -> ``scaling`` (log(y + 3), standardisation) ->
``model`` (TCN, LSTM, GRU) -> ``windows`` (batches) -> ``train`` -> ``checkpoint`` ->
``estimator`` (the query API: power and energy of skills).
"""

from tmskills.learn.estimator import EnergyEstimator
from tmskills.learn.model import receptive_field
from tmskills.learn.train import TrainConfig, TrainResult, train
from tmskills.schema import energy_from_power

__all__ = ["EnergyEstimator", "TrainConfig", "TrainResult", "energy_from_power", "receptive_field", "train"]
