# hydra/launcher=ray_cluster: a sweep's jobs as tasks of a running Ray cluster (hydra-ray-launcher, the `ray` extra).
#   rewardpipe train -m seed=1,2,3 hydra/launcher=ray_cluster hydra.launcher.ray.init.address=ray://<head>:10001
# Every node needs rewardpipe installed, and the paths a job reads and writes (run_dir, demos, datasets) on shared storage.
# hydra/launcher=ray (the plugin's own config) starts a local Ray instance instead.
defaults:
  - ray                       # the plugin's launcher config: hydra.launcher.ray.init (ray.init's arguments), .remote (ray.remote's)

ray:
  init:
    address: auto             # auto: the cluster this machine belongs to; ray://<head>:10001 (Ray Client); RAY_ADDRESS overrides both
    object_store_memory: null # the plugin sets 75 MB for a local instance, and ray.init refuses any when joining a cluster
