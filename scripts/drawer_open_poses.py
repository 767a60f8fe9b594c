"""Where SAC's drawer-open-v3 policies leave the hand, beside the scripted expert's pull: pictures and offsets.

Every plateau policy of README's drawer-open runs parks the hand ~1 cm in front of the handle and ~3.5 cm under it
(``scripts/sac_value_check.py --episodes``). This renders that pose for each run (its deterministic policy at step
``--step`` of an evaluation-seed episode, from the run's last checkpoint) and the expert's first step that moves the
drawer, from the side and the front, and writes the hand's and both finger tips' offsets from the handle and the
fingers' opening (observation entry 3: 0.3 shut, 1 open) per pose:

    MUJOCO_GL=egl python scripts/drawer_open_poses.py 'runs/sac-gt/drawer-open-v3/tau0.05-*' --out docs/figures/drawer-open-poses

``out/poses.png`` and ``.pdf`` (one row a pose), ``out/poses.json``; the last stdout line is that JSON.
"""
from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

from pipeline.envs import GRIPPER_ACTION, make_gym_env  # noqa: E402
from pipeline.experts import expert_policy_class  # noqa: E402
from pipeline.io import write_json_atomic  # noqa: E402
from pipeline.plot import save_figure  # noqa: E402
from pipeline.rl.ppo import EVAL_SEED_OFFSET  # noqa: E402
from pipeline.rl.sac import rebuild_finished_run  # noqa: E402
from pipeline.runs import finished_run, load_run_config  # noqa: E402
from transforms import PinnedAction  # noqa: E402

TASK = "drawer-open-v3"
VIEWS = {"side": 0.0, "front": 90.0}  # camera azimuths around the handle: along x (y-z plane), along y (x-z plane)


def pose(env) -> dict:
    """The hand's (Meta-World's tcp) and the finger tips' offsets from the handle, in cm, and the fingers' opening."""
    unwrapped = env.unwrapped
    observation = unwrapped._get_obs()
    handle = observation[4:7]
    tips = {name: unwrapped._get_site_pos(site) - handle for name, site in (("rear_tip", "leftEndEffector"),
                                                                        ("front_tip", "rightEndEffector"))}
    return {"hand": (100 * (observation[0:3] - handle)).round(1).tolist(), "opening": round(float(observation[3]), 3),
            **{name: (100 * offset).round(1).tolist() for name, offset in tips.items()}}


def render(env, size: int = 360) -> dict[str, np.ndarray]:
    unwrapped = env.unwrapped
    renderer = mujoco.Renderer(unwrapped.model, size, size)
    camera = mujoco.MjvCamera()
    camera.lookat[:] = unwrapped._get_obs()[4:7]
    camera.distance, camera.elevation = 0.45, -5.0
    images = {}
    for view, azimuth in VIEWS.items():
        camera.azimuth = azimuth
        renderer.update_scene(unwrapped.data, camera=camera)
        images[view] = renderer.render().copy()
    renderer.close()
    return images


def expert_pull(seed: int) -> tuple[dict, dict]:
    """The scripted expert's first step that has moved the drawer 1 cm: its pose and pictures."""
    env = make_gym_env(TASK, seed)
    observation, _ = env.reset(seed=seed)
    expert, start = expert_policy_class(TASK)(), observation[5]
    for _ in range(env.unwrapped.max_path_length):
        observation, *_ = env.step(expert.get_action(observation))
        if start - observation[5] > 0.01:
            break
    return pose(env), render(env)


@torch.no_grad()
def policy_pose(run_dir: Path, step: int) -> tuple[dict, dict]:
    """The run's deterministic policy after ``step`` steps of an evaluation-seed episode: its pose and pictures."""
    cfg, trainer = rebuild_finished_run(run_dir)
    actor = trainer.loss_module.actor_network
    pin = None if cfg.env.gripper_effort is None else PinnedAction(GRIPPER_ACTION, cfg.env.gripper_effort)  # as trained
    seed = cfg.seed + EVAL_SEED_OFFSET
    env = make_gym_env(TASK, seed)
    observation, _ = env.reset(seed=seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(step):
            data = TensorDict(observation=torch.as_tensor(observation, dtype=torch.float32)[None], batch_size=[1])
            data = actor(data) if pin is None else pin.inv(actor(data))
            observation, *_ = env.step(data["action"][0].numpy())
    return {"run": str(run_dir), "name": cfg.name, "seed": cfg.seed, "frames": trainer.collected_frames} | pose(env), render(env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run dirs or globs of drawer-open-v3 SAC runs (rewardpipe train)")
    parser.add_argument("--step", type=int, default=200, help="the episode step at which a policy's pose is read")
    parser.add_argument("--expert-seed", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    # a rebuilt Trainer resumes, which drops the log rows after its checkpoint: finished runs only (pipeline.runs)
    run_dirs = sorted({Path(path) for pattern in args.runs for path in glob.glob(pattern) if finished_run(Path(path))})
    for run_dir in run_dirs:
        if (task := load_run_config(run_dir).env.task) != TASK:
            parser.error(f"{run_dir} is a run of {task}, not {TASK}")
    if not run_dirs:
        parser.error(f"no finished run dir (a config.yaml and a checkpoint at collector.total_frames) matches {' '.join(args.runs)}")
    expert_row, expert_images = expert_pull(args.expert_seed)
    rows, pictures = [dict(name="scripted expert, first 1 cm of pull", seed=args.expert_seed) | expert_row], [expert_images]
    for run_dir in run_dirs:
        row, images = policy_pose(run_dir, args.step)
        rows.append(row)
        pictures.append(images)
    figure, axes = plt.subplots(len(rows), len(VIEWS), figsize=(2.6 * len(VIEWS), 2.6 * len(rows)), squeeze=False)
    for row, images, line in zip(rows, pictures, axes):
        for (view, image), axis in zip(images.items(), line):
            axis.imshow(image)
            axis.set_xticks([]), axis.set_yticks([])
            axis.set_title(f"{row['name']} s{row['seed']} ({view})\nhand {row['hand']} cm, open {row['opening']}", fontsize=6)
    figure.tight_layout()
    save_figure(figure, args.out / "poses")
    write_json_atomic(args.out / "poses.json", {"poses": rows})
    print(json.dumps({"poses": rows}))


if __name__ == "__main__":
    main()
