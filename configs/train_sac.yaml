# rewardpipe train learner=sac: SAC on one Meta-World task, PEBBLE/HS22 defaults on TorchRL parts (pipeline/rl/sac.py).
# Override any key on the command line: rewardpipe train learner=sac env.task=drawer-open-v3 collector.total_frames=100000
# Running the same command again resumes the run in run_dir from its last checkpoint.
defaults:
  - train_sac_schema   # types and ranges (pipeline/config/)
  - _self_

algorithm: sac            # names this schema (pipeline.config.schema_of); not to be overridden
seed: 1                   # seeds networks, envs (goals), random frames, minibatches and feedback; same seed, same first losses
name: sac-${reward.kind}  # the variant's name in run_dir (experiment configs set their own)
run_dir: runs/train/${env.task}/${name}-seed${seed}   # logs, checkpoints (with the replay buffer), config.yaml
num_threads: 1            # torch CPU threads
device: auto              # networks, losses and sampled minibatches: auto (a GPU when present) | cpu | cuda | cuda:N; envs stay on the CPU
progress: true            # progress bar

env:
  task: drawer-open-v3    # Meta-World v3 task name (pipeline.envs.TASKS)
  num_envs: 4             # envs stepped as one batch (PEBBLE: 1)
  num_workers: 1          # processes the envs are spread over (must divide num_envs and eval.num_episodes)
  max_episode_steps: 500  # Meta-World truncates at 500; episodes never terminate (the TD target always bootstraps)
  gripper_effort: null    # null: the policy sets the gripper (4 actions) | a constant effort for it (-1 open, as the
                          # scripted experts hold it; +1 shut), the policy moves the hand alone (transforms/PinnedAction);
                          # needs reward.kind=env, no expert episodes. Open on drawer-open-v3 (seed 1, 200k): the same
                          # plateau, the hand pressed on the handle's front (README, "Where the hand parks")

collector:
  frames_per_batch: 200   # frames per batch, all envs together (50 steps of each of 4 envs); updates follow each batch
  total_frames: 50000     # a CPU-sized run; PEBBLE trains Meta-World tasks for 1M frames
  init_random_frames: 2000  # uniformly random actions first, no updates until then (PEBBLE: num_seed_steps 5000; 2000
                            # let door-close-v3 learn by 18-26k frames, README; preference runs want more segments to label)
  noise_beta: 0.0         # the policy's sampling noise, correlated in time: power ~ 1 / f^beta over each episode (0: white,
                          # SAC's own; 1: pink, Eberhard et al. 2023; 2: red). pipeline/rl/colored_noise.py. Pink on
                          # drawer-open-v3 (seed 1, 200k): the caging plateau sooner, never left (README)
  backend: local          # local: one Collector in the learner's process | ray: TorchRL's RayCollector (pip install 'rewardpipe[ray]')
  num_collectors: 1       # ray: worker processes, each stepping num_envs / num_collectors envs (must divide env.num_envs)
  ray_address: null       # ray: a running cluster to join (host:6379, or auto on one of its nodes); null: a local Ray instance

buffer:
  capacity: 100000        # transitions kept (PEBBLE: 1M); memory-mapped, saved with every checkpoint (~37 MB at 100k)
  batch_size: 256         # transitions per update (PEBBLE / HS22: 512; SAC's paper and CleanRL: 256, half the CPU cost)
  expert_episodes: 0      # episodes of the task's scripted expert (action noise 0.1) stored before the first update, as
                          # SACfD's / RLPD's demonstrations: not counted in collector.total_frames, overwritten once the
                          # ring wraps; a diagnostic of exploration (drawer-open's plateau, README), 0: none
  expert_fraction: null   # null: the expert episodes in the ring, sampled as any transition | a share of every minibatch
                          # drawn from them, kept apart and never overwritten (RLPD's symmetric sampling: 0.5)
  priority_alpha: null    # null: uniform sampling | prioritized replay (Schaul et al. 2016; TorchRL's PrioritizedSampler):
                          # rows drawn with probability ~ |TD error|^alpha (PER: 0.6), so rare successes are replayed
                          # until the critics fit them; not with expert_fraction. drawer-open-v3 at 0.6 (seed 1, 200k):
                          # 10-15 batches with a success per seed against 3 (pink noise), 0.06 over 180k-200k (3 seeds); +5% per update (README)
  priority_beta: 0.4      # with priority_alpha: the importance weights' exponent on the critic loss (PER: 0.4 to 1)

model:
  hidden_sizes: [256, 256]  # actor and each critic (PEBBLE: 3x256, HS22: 2x1024; 2x256 is CPU-sized)
  activation: relu        # relu | tanh
  critic_layer_norm: false  # a parameter-free LayerNorm after each critic hidden layer (RLPD, BRO)

loss:
  gamma: 0.99             # discount
  alpha_init: 0.1         # initial entropy temperature (PEBBLE: init_temperature 0.1)
  target_entropy: null    # entropy target of the temperature; null: -action_dim (-4)
  n_steps: 1              # TD(n) targets: the rewards of n steps, then gamma^n V (1: TD(0), SACLoss's); the window
                          # stops at an episode's or a batch's end; a learned reward's sums are redone after each relabel.
                          # 10 with tau 0.05 and critic_layer_norm: door-close-v3 0.96 over seeds 1-3 at 30k (README)
  max_reward: null        # the task's largest reward a step (Meta-World v3: 10): the target critics' Q(s', a') is
                          # capped at max_reward / (1 - gamma), the most a state can return (null: no cap, SACLoss's
                          # target). Failing door-close-v3 seeds' critics grew to 1.4-1.75x that after they lost the
                          # door; the cap holds them at it but did not keep the door closed (README)

optim:
  lr: 3.0e-4              # Adam learning rate of actor, critics and temperature (one Adam over all)
  alpha_lr: null          # the temperature's own learning rate (null: lr). Adam moves log(alpha) by at most ~lr per
                          # update, so at 3e-4 the temperature cannot follow the entropy crash after the random frames
  tau: 0.005              # Polyak rate of the target critics, after every update (PEBBLE, CleanRL). At 0.005 the targets
                          # trail by ~200 updates and a 30k-frame run backs its TD target up only ~70 times: Q at an
                          # episode's start reads 1% of what it returns (scripts/sac_value_check.py); 0.05 tracks it
                          # (420 vs 503) but closed door-close-v3 no more often (0.65 against 0.62 over 6 seeds; README)
  utd_ratio: 0.5          # updates per collected frame (PEBBLE: 1); updates per batch = utd_ratio * frames_per_batch;
                          # 0.5: door-close-v3 closed by 30k frames in 3 of 6 seeds at ~100 frames/s on one CPU core;
                          # 1.0 was no better there (2 of 5, twice the CPU; README); on drawer-open-v3 (tau 0.05, 200k)
                          # 1.0 solved seed 3 (0.98), not seeds 1, 2 (0.36 over seeds 1-3; 0.5: 0.02): the best setting there
  max_grad_norm: null     # clip of the global gradient norm (null: none, as PEBBLE)

reward:
  kind: env               # env: the task's reward (SAC on the ground truth) | preference: PreferenceReward of a reward model
  preference:             # the learned reward (transforms/preference_reward.py), used when kind: preference
    path: null            # a reward_ensemble.safetensors (rewardpipe pretrain / train-reward / adapt); null: a fresh ensemble
    hidden_dim: 256       # width of a fresh ensemble (a loaded one keeps its own)
    ensemble_size: 3      # members of a fresh ensemble (PEBBLE: 3)
    output: tanh          # a fresh ensemble's last activation: tanh (PEBBLE's, rewards in (-1, 1)) | linear (unbounded;
                          # tried against saturation on door-close, no better: README, "Prior-policy data")
    scale: 1.0            # reward = scale * mean_m r_m(s, a) + loc (fixed, so buffer and env agree)
    loc: 0.0              # added after scaling

feedback:                 # online preference feedback (pipeline/rl/feedback.py), on when budget > 0
  budget: 0               # total queries over the run; 0: no feedback (the reward model stays as loaded)
  queries_per_session: 10 # queries labelled per session (the budget must hold at least one)
  every_frames: 5000      # frames between sessions
  start_frame: ${collector.init_random_frames}  # frames before the first session (segments come from the random frames)
  method: disagreement    # uniform | disagreement (std over members of P) | entropy (of the members' mean P)
  teacher: oracle         # the simulated teacher (B-Pref presets: oracle, noisy, mistake, skip, myopic, equal) | human (feedback.human)
  update: train           # train: Adam epochs on all labels so far (PEBBLE) | adapt: SGD steps from the meta-init in reward.preference.path (few-shot)
  segment_length: 25      # steps per segment (the report: 25)
  num_candidates: 200     # random segment pairs the queries are chosen from, per session
  recent_frames: 20000    # segments are drawn from the newest transitions of the buffer
  adapt_steps: 75         # adapt: full-batch SGD steps (rewardpipe adapt's default)
  adapt_lr: 0.01          # adapt: SGD step size (pretrain's inner_lr)
  epochs: 50              # train: passes over all labels per session
  batch_size: 128         # train: pairs per Adam step (PEBBLE: 128)
  lr: 3.0e-4              # train: Adam step size (PEBBLE: 3e-4)
  unsupervised_frames: 0  # PEBBLE's unsupervised phase after the random frames: learn from a state-entropy bonus
                          # for this many frames (0: none); then start_frame must be >= init_random_frames + this
  entropy_k: 5            # the bonus is the distance to the k-th nearest stored observation (PEBBLE: 5)
  reward_std: null        # after each update, rescale the learned reward to mean 0 and this std over the buffer
                          # (null: keep reward.preference.scale/loc). A Bradley-Terry model is fit up to its scale:
                          # few-shot door-close runs' rewards had std ~0.25 where the env's had ~2 (README)
  prior_set: null         # the report's prior-policy data: a preference set whose valid_prior split holds env.task's
                          # expert episodes; candidate pairs then also set recent segments against expert ones
                          # (null: the agent's segments only, PEBBLE's and HS22's loop)
  prior_fraction: 0.5     # with prior_set: the fraction of candidate pairs whose second segment is an expert's
  num_prior_pairs: 0      # with prior_set: pairs of two expert segments at random times, labelled once by the teacher
                          # outside the budget (the report's prior data carries its own labels) and fit in every update
  human:                  # teacher=human: a person labels each session in the browser while training waits (pipeline/labelling)
    host: 127.0.0.1       # address of the labelling page (127.0.0.1: this machine only)
    port: 8765            # its port (0: any free port, printed at the start)
    answers: null         # the answers file (JSON lines, appended); null: run_dir/answers.jsonl
    timeout_s: 600        # how long training waits for one session's answers
    on_timeout: skip      # unanswered queries then: skip (no label) | teacher (labelled by fallback_teacher)
    fallback_teacher: oracle  # simulated teacher of on_timeout=teacher (a B-Pref preset)
    width: 240            # clip frame width in pixels
    height: 240           # clip frame height in pixels
    camera: corner        # MuJoCo camera: corner, corner2, corner3, corner4, topview, behindGripper, gripperPOV
    frame_stride: 2       # render every n-th step of a segment (frames are rendered from states stored in the buffer)
    fps: 10               # playback frames per second on the page
    render_ahead: 10      # queries whose clips are rendered ahead of the person (one session's worth)

logger:
  backend: csv            # csv (run_dir/logs/scalars/<metric>.csv: frames,value) | tensorboard
  video_format: gif       # unused by SAC (no videos yet); kept for the shared logger section

eval:
  every_frames: 5000      # frames between evaluations with the deterministic policy; 0: none
  num_episodes: 4         # evaluation episodes (one batch of envs), success = max of success over each episode
  video: false            # not supported by SAC runs yet
  video_steps: 100        # unused by SAC

checkpoint:
  every_frames: 10000     # a checkpoint (networks, optimiser, buffer, reward model, labels) after each batch past this
                          # many frames since the last one, at the end, and on SIGINT/SIGTERM
  keep_last: 2            # checkpoints kept in run_dir/checkpoints

hydra:
  job:
    name: train
  run:
    dir: ${run_dir}
  sweep:
    dir: runs/train-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
