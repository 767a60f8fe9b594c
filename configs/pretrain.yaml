# rewardpipe pretrain: a reward ensemble meta-learned across the training tasks of a preference set (HS22's pre-training).
# Override any key on the command line: rewardpipe pretrain algorithm=reptile inner_steps=5 outer_lr=0.1
# Running the same command again resumes the run in out from its last checkpoint (outer_steps may grow).
defaults:
  - pretrain_schema       # types and ranges (pipeline/config/)
  - _self_

# --- data: pairs drawn once per task, stored as query tables ---
dataset_root: data/preference_sets/seed0   # a set built by `rewardpipe dataset`; its train tasks are meta-trained on
segment_length: 25        # k, steps per segment (the report: 25)
discounted_labels: false  # false: the report's summed returns; true: HS22's returns discounted by 0.99
teacher: oracle           # B-Pref teacher preset of the labels: oracle, noisy, mistake, skip, myopic, equal
pairs_per_task: 1000      # pairs drawn and labelled once per training task (skipped queries are dropped)
support_pairs: 64         # pairs per task and outer step for the inner steps
query_pairs: 64           # pairs per task and outer step for the outer loss, disjoint from the support pairs

# --- model ---
ensemble_size: 3          # reward networks meta-learned together (PEBBLE: 3)
hidden_dim: 256           # width of both hidden layers (the report: 256)

# --- meta-learning (pipeline/meta/algorithms.py) ---
algorithm: maml           # maml | fomaml | reptile | iterated_maml
inner_lr: 0.01            # alpha, the inner SGD step size (reptile: its inner optimiser's)
inner_steps: 1            # eta, inner steps per task (iterated_maml: several)
outer_lr: 1.0e-3          # beta, the outer Adam step size (reptile: epsilon, typically 0.1 to 1)
inner_optimizer: sgd      # sgd | adam; adam for reptile only
learn_inner_lr: false     # Meta-SGD step sizes per parameter entry (maml, iterated_maml)
tasks_per_step: 5         # meta-batch: training tasks drawn per outer step, without replacement
exclude_tasks: null       # training tasks of the set left out, e.g. [drawer-close-v3, door-open-v3]: the reversed twins
                          # of the test tasks drawer-open-v3 and door-close-v3 (README: reward transfer); null: none
mirror_tasks: false       # true: each training task also as its mirror image in y (pipeline.envs.mirror_y), labels
                          # kept, so that no forward/backward prior is learned (README: reward transfer); twice the tasks
outer_steps: 1000         # meta-updates (the report: 1000 epochs)

# --- validation on the set's held-out (valid) tasks ---
valid_every: 50           # outer steps between validations; 0: none
valid_adapt_pairs: 32     # K teacher-labelled pairs per valid task to adapt on (drawn from its training episodes)
valid_heldout_pairs: 500  # oracle-labelled pairs per valid task from its held-out episodes, to score on
valid_adapt_steps: 10     # full-batch SGD steps of adapt() at inner_lr (or the learned step sizes)
heldout_episode_fraction: 0.2   # share of each valid task's episodes held out, drawn with seed

# --- checkpoint, logs ---
checkpoint_every: 50      # outer steps between checkpoints (torchrl.checkpoint in out/checkpoints: learner, optimiser, sampler, logs)
seed: 0                   # seeds the pairs, the teacher's draws, the weights and the per-step task and pair draws
out: runs/pretrain/${algorithm}/steps${inner_steps}-seed${seed}   # checkpoints/, logs/ (CSVLogger), query tables, log.csv, valid.csv
progress: true            # the Trainer's progress bar of outer steps (train and val post-adaptation accuracy)
num_threads: 1            # torch CPU threads (1: one core per run; sweeps run side by side)
device: auto              # the reward model and its batches: auto (a GPU when present) | cpu | cuda | cuda:N

hydra:
  job:
    name: pretrain
  run:
    dir: ${out}/hydra
  sweep:
    dir: runs/pretrain-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
