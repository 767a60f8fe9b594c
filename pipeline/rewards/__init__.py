"""Learned rewards: the reward-model ensemble and its Bradley-Terry preference loss."""
from pipeline.rewards.bradley_terry import BradleyTerryLoss, evaluate_reward_model, fit_epoch, train_reward_model
from pipeline.rewards.model import (
    RewardArchitecture,
    RewardEnsemble,
    RewardMeanStd,
    RewardModel,
    reward_module,
)

__all__ = [
    "RewardArchitecture",
    "RewardModel",
    "RewardEnsemble",
    "RewardMeanStd",
    "reward_module",
    "BradleyTerryLoss",
    "evaluate_reward_model",
    "fit_epoch",
    "train_reward_model",
]
