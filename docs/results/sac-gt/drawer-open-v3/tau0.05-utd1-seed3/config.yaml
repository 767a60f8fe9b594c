seed: 3
name: tau0.05-utd1
run_dir: runs/sac-gt/drawer-open-v3/tau0.05-utd1-seed3
num_threads: 1
device: auto
progress: false
algorithm: sac
env:
  task: drawer-open-v3
  num_envs: 4
  num_workers: 1
  max_episode_steps: 500
  gripper_effort: null
collector:
  frames_per_batch: 200
  total_frames: 500000
  backend: local
  num_collectors: 1
  ray_address: null
  init_random_frames: 2000
  noise_beta: 0.0
buffer:
  capacity: 100000
  batch_size: 256
  expert_episodes: 0
  expert_fraction: null
  priority_alpha: null
  priority_beta: 0.4
model:
  hidden_sizes:
  - 256
  - 256
  activation: relu
  critic_layer_norm: false
loss:
  gamma: 0.99
  alpha_init: 0.1
  target_entropy: null
  max_reward: null
  n_steps: 1
optim:
  lr: 0.0003
  alpha_lr: null
  tau: 0.05
  utd_ratio: 1.0
  max_grad_norm: null
reward:
  kind: env
  preference:
    path: null
    hidden_dim: 256
    ensemble_size: 3
    output: tanh
    scale: 1.0
    loc: 0.0
feedback:
  budget: 0
  queries_per_session: 10
  every_frames: 5000
  start_frame: 2000
  method: disagreement
  teacher: oracle
  update: train
  segment_length: 25
  num_candidates: 200
  recent_frames: 20000
  adapt_steps: 75
  adapt_lr: 0.01
  epochs: 50
  batch_size: 128
  lr: 0.0003
  unsupervised_frames: 0
  entropy_k: 5
  reward_std: null
  prior_set: null
  prior_fraction: 0.5
  num_prior_pairs: 0
  human:
    host: 127.0.0.1
    port: 8765
    width: 240
    height: 240
    camera: corner
    frame_stride: 2
    fps: 10.0
    render_ahead: 10
    answers: null
    timeout_s: 600.0
    on_timeout: skip
    fallback_teacher: oracle
logger:
  backend: csv
  video_format: gif
eval:
  every_frames: 10000
  num_episodes: 4
  video: false
  video_steps: 100
checkpoint:
  every_frames: 10000
  keep_last: 2
