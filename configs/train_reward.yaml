# rewardpipe train-reward: a reward ensemble trained from scratch on one task's preferences (the PEBBLE-style baseline).
# Override any key on the command line: rewardpipe train-reward task=lever-pull-v3 num_train_pairs=2000
# Running the same command again resumes the run in out from its last checkpoint.
defaults:
  - train_reward_schema   # types and ranges (pipeline/config/)
  - _self_

dataset_root: data/preference_sets/seed0   # a set built by `rewardpipe dataset`
split: valid              # train | valid | valid_prior
task: drawer-open-v3      # a task of that split
segment_length: 25        # k, steps per segment (the report: 25; 50 is its other length)
discounted_labels: false  # false: the report's summed returns; true: HS22's returns discounted by 0.99
teacher: oracle           # B-Pref teacher preset of the training labels: oracle, noisy, mistake, skip, myopic, equal
num_train_pairs: 500      # pairs drawn from the training episodes (skipped queries are dropped)
num_heldout_pairs: 1000   # pairs drawn from the held-out episodes, labelled by the oracle (true preferences)
heldout_episode_fraction: 0.2   # share of the task's episodes held out, drawn with seed
ensemble_size: 3          # reward networks trained together (PEBBLE: 3)
hidden_dim: 256           # width of both hidden layers (the report and PEBBLE: 256)
epochs: 50                # passes over the training pairs
batch_size: 128           # pairs per Adam step (PEBBLE: 128)
lr: 3.0e-4                # Adam step size (PEBBLE: 3e-4)
seed: 0                   # seeds the held-out split, the pairs, the teacher's draws, the weights and the shuffles
out: runs/train_reward/${task}/pairs${num_train_pairs}-seed${seed}   # checkpoints, query tables, log.csv
progress: true            # progress bar of epochs
num_threads: 1            # torch CPU threads (1: one core per run; sweeps run side by side)
device: auto              # the reward model and its batches: auto (a GPU when present) | cpu | cuda | cuda:N

hydra:
  job:
    name: train_reward
  run:
    dir: ${out}/hydra
  sweep:
    dir: runs/train_reward-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
