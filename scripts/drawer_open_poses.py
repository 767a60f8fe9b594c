"""Where SAC's drawer-open-v3 policies leave the hand, beside the scripted expert's pull: pictures and offsets.

Every plateau policy of README's drawer-open runs parks the hand ~1 cm in front of the handle and ~3.5 cm under it
(``scripts/sac_value_check.py --episodes``). This renders that pose for each run (its deterministic policy at step
``--step`` of an evaluation-seed episode, from the run's last checkpoint, or its first step that has moved the drawer
1 cm if that comes earlier: a policy that pulls is pictured pulling) and the expert's first such step, from the side and
the front, and writes the hand's and both finger tips' offsets from the handle, the fingers' opening (observation entry
3: 0.3 shut, 1 open), the step and whether the drawer had moved, per pose:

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


PULL = 0.01  # m the drawer's handle has moved toward the goal (observation entry 5 falls as the drawer opens)


def step_until_pull(env, act, seed: int, max_steps: int) -> dict:
    """Reset ``env`` with ``seed`` and step ``act(observation)`` until the drawer has moved :data:`PULL` or for
    ``max_steps``; the pose there, with the step and whether the drawer moved (the pictures: :func:`render`)."""
    observation, _ = env.reset(seed=seed)
    start, pulled, steps = observation[5], False, 0
    while steps < max_steps and not pulled:
        observation, *_ = env.step(act(observation))
        steps, pulled = steps + 1, bool(start - observation[5] > PULL)
    return pose(env) | {"step": steps, "pulled": pulled}


def expert_pull(seed: int) -> tuple[dict, dict]:
    """The scripted expert's first step that has moved the drawer 1 cm: its pose and pictures."""
    env = make_gym_env(TASK, seed)
    row = step_until_pull(env, expert_policy_class(TASK)().get_action, seed, env.unwrapped.max_path_length)
    return row, render(env)


@torch.no_grad()
def policy_pose(run_dir: Path, step: int, episodes: int = 1) -> tuple[dict, dict]:
    """The run's deterministic policy in ``episodes`` evaluation-seed episodes (goals of their own), each after ``step``
    steps or at its first step that has moved the drawer 1 cm if earlier: the pose and pictures of the first episode that
    pulls (else of the first episode), and in how many of them the drawer moved (``pulls`` of ``episodes``)."""
    cfg, trainer = rebuild_finished_run(run_dir)
    actor = trainer.loss_module.actor_network
    pin = None if cfg.env.gripper_effort is None else PinnedAction(GRIPPER_ACTION, cfg.env.gripper_effort)  # as trained

    def act(observation: np.ndarray) -> np.ndarray:
        data = actor(TensorDict(observation=torch.as_tensor(observation, dtype=torch.float32)[None], batch_size=[1]))
        return (data if pin is None else pin.inv(data))["action"][0].numpy()

    pictured, pulls = None, 0
    for seed in range(cfg.seed + EVAL_SEED_OFFSET, cfg.seed + EVAL_SEED_OFFSET + episodes):
        env = make_gym_env(TASK, seed)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            row = step_until_pull(env, act, seed, step)
        pulls += row["pulled"]
        if pictured is None or (row["pulled"] and not pictured[0]["pulled"]):
            pictured = row | {"episode_seed": seed}, render(env)
    row, images = pictured
    return {"run": str(run_dir), "name": cfg.name, "seed": cfg.seed, "frames": trainer.collected_frames,
            "pulls": pulls, "episodes": episodes} | row, images


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run dirs or globs of drawer-open-v3 SAC runs (rewardpipe train)")
    parser.add_argument("--step", type=int, default=200, help="the episode step at which a policy's pose is read, unless it moves the drawer earlier")
    parser.add_argument("--episodes", type=int, default=1, help="evaluation-seed episodes per policy; the first that pulls is pictured")
    parser.add_argument("--expert-seed", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    for name in ("step", "episodes"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} {getattr(args, name)}: must be at least 1")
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
        row, images = policy_pose(run_dir, args.step, args.episodes)
        rows.append(row)
        pictures.append(images)
    figure, axes = plt.subplots(len(rows), len(VIEWS), figsize=(2.6 * len(VIEWS), 2.6 * len(rows)), squeeze=False)
    for row, images, line in zip(rows, pictures, axes):
        for (view, image), axis in zip(images.items(), line):
            axis.imshow(image)
            axis.set_xticks([]), axis.set_yticks([])
            axis.set_title(f"{row['name']} s{row['seed']} ({view})\nstep {row['step']}{', pulling' if row['pulled'] else ''}, "
                           f"open {row['opening']}\nhand {row['hand']} cm", fontsize=6)
    figure.tight_layout()
    save_figure(figure, args.out / "poses")
    write_json_atomic(args.out / "poses.json", {"poses": rows})
    print(json.dumps({"poses": rows}))


if __name__ == "__main__":
    main()
