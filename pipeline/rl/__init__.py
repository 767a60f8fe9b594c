"""Learners assembled from TorchRL parts: PPO and SAC on TorchRL's Trainer, their models, hooks and reward transforms."""
from pipeline.rl.hooks import EpisodeStats, Evaluation, ObservationStatsHook, OptimizationStats, ReplayBufferHook
from pipeline.rl.models import RunningNorm, make_actor, make_critic
from pipeline.rl.ppo import estimate_advantages, make_ppo_env, make_ppo_reward, make_ppo_trainer, train_ppo
from pipeline.rl.rewards import make_reward_postproc, make_reward_transform
from pipeline.rl.sac import make_sac_trainer, train_sac
from pipeline.rl.feedback import EpisodeIndex, FeedbackHook

__all__ = [
    "make_ppo_env",
    "make_ppo_reward",
    "estimate_advantages",
    "make_ppo_trainer",
    "train_ppo",
    "make_sac_trainer",
    "train_sac",
    "FeedbackHook",
    "EpisodeIndex",
    "RunningNorm",
    "make_actor",
    "make_critic",
    "make_reward_transform",
    "make_reward_postproc",
    "ReplayBufferHook",
    "ObservationStatsHook",
    "EpisodeStats",
    "OptimizationStats",
    "Evaluation",
]
