"""Learners assembled from TorchRL parts: PPO on TorchRL's Trainer, its models, hooks and reward transforms."""
from pipeline.rl.hooks import EpisodeStats, Evaluation, OptimizationStats, ReplayBufferHook, resume
from pipeline.rl.models import make_actor, make_critic
from pipeline.rl.ppo import make_ppo_env, make_ppo_trainer, train_ppo
from pipeline.rl.rewards import ReturnScaling, make_reward_transform

__all__ = [
    "make_ppo_env",
    "make_ppo_trainer",
    "train_ppo",
    "make_actor",
    "make_critic",
    "make_reward_transform",
    "ReturnScaling",
    "ReplayBufferHook",
    "EpisodeStats",
    "OptimizationStats",
    "Evaluation",
    "resume",
]
