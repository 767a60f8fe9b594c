# rewardpipe adapt: a reward ensemble adapted to one valid task of a preference set from K chosen queries (HS22's adaptation).
# Override any key on the command line: rewardpipe adapt init=runs/pretrain/maml/steps1-seed0/reward_ensemble.safetensors num_queries=25 method=disagreement
defaults:
  - adapt_schema          # types and ranges (pipeline/config/)
  - _self_

# --- the model to adapt ---
init: scratch             # a reward_ensemble.safetensors (rewardpipe pretrain or train-reward), or scratch: fresh weights seeded by seed
ensemble_size: 3          # members; must match init's checkpoint (PEBBLE: 3)
hidden_dim: 256           # width of both hidden layers; must match init's checkpoint (the report: 256)

# --- data: one valid task of a set built by `rewardpipe dataset` ---
dataset_root: data/preference_sets/seed0   # a set built by `rewardpipe dataset`; task is one of its valid tasks
task: drawer-open-v3      # a valid task of the set (the report: drawer-open, lever-pull, shelf-place, sweep-into)
segment_length: 25        # k, steps per segment (the report: 25)
discounted_labels: false  # false: the report's summed returns; true: HS22's returns discounted by 0.99
teacher: oracle           # B-Pref teacher preset of the queries' labels: oracle, noisy, mistake, skip, myopic, equal
heldout_episode_fraction: 0.2   # share of the task's valid episodes held out for scoring, drawn with seed

# --- queries ---
num_candidates: 500       # pairs of the adaptation episodes drawn and labelled as the pool to choose from
num_queries: 25           # K, the pairs chosen from the pool to adapt on (e.g. 10, 25, 50, 100)
method: disagreement      # uniform | disagreement (std over members of P) | entropy (of the members' mean P)
labels: null              # a person's answers.jsonl (rewardpipe label on this run's queries_adapt.safetensors): they replace the teacher's labels of the chosen queries; unanswered and skipped ones are dropped

# --- prior-policy data (the set's valid_prior split) ---
prior: none               # none | mixed (prior episodes join the pool of extra pairs) | reweighted (and their rewards scaled)
num_prior_pairs: 100      # extra teacher-labelled pairs among the adaptation and prior episodes (mixed, reweighted)
prior_reward_scale: 1.5   # reweighted: factor on the prior episodes' rewards before labelling (the report: 1.5)
prior_sampling_weight: 1  # each prior episode drawn this many times as often as an adaptation episode (the report's future work)

# --- adaptation and scoring ---
steps: 75                 # full-batch steps of adapt() (the report: 75 epochs of plain SGD)
lr: 0.01                  # step size (SGD: pretrain's inner_lr)
optimizer: sgd            # sgd (the report's adaptation) | adam (full-batch Adam: a strong recipe for init=scratch)
weight_decay: 0.0         # L2 coefficient on the weights during adaptation
adapt_layers: all         # all | last: step only the output layer (the meta-init's features kept)
learned_lr: false         # true: SGD at the init's learned per-parameter step sizes (a Meta-SGD pretrain run's inner_lrs.safetensors); lr unused
num_heldout_pairs: 500    # oracle-labelled pairs of the held-out episodes, scored before and after
seed: 0                   # seeds the split, the pool, the teacher's draws, the prior pairs, the uniform choice, scratch weights
out: runs/adapt/${task}/${method}-K${num_queries}-${prior}-seed${seed}   # adapted ensemble, query tables, result.json
num_threads: 1            # torch CPU threads (1: one core per run; sweeps run side by side)
device: auto              # the reward model and its batches: auto (a GPU when present) | cpu | cuda | cuda:N

hydra:
  job:
    name: adapt
  run:
    dir: ${out}/hydra
  sweep:
    dir: runs/adapt-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
