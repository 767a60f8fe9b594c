# @package _global_
# Vanilla PPO on the task's own reward (CleanRL's ppo_continuous_action defaults).
name: vanilla
reward:
  kind: env
