"""Meta-World v3 tasks as TorchRL environments: one task (:mod:`.metaworld_env`), batches of them and
multi-task batches (:mod:`.batched`)."""
from pipeline.envs.batched import BatchedMetaWorldEnv, make_batched_env, make_multitask_env
from pipeline.envs.metaworld_env import (
    ACTION_DIM,
    GRIPPER_ACTION,
    ENV_BYTES,
    GOAL_SLICE,
    MAX_EPISODE_STEPS,
    MIRROR_PLANE_Y,
    MUJOCO_STATE_KEY,
    NUM_GOALS,
    OBS_DIM,
    PROCESS_BYTES,
    TASKS,
    GoalVariation,
    MetaWorldInfoReader,
    RecordMujocoState,
    check_episode_steps,
    check_task,
    check_tasks,
    goal_positions,
    goal_variations,
    make_env,
    make_gym_env,
    mirror_y,
    mujoco_state,
    set_mujoco_state,
)

__all__ = [
    "TASKS", "NUM_GOALS", "MAX_EPISODE_STEPS", "ENV_BYTES", "PROCESS_BYTES", "OBS_DIM", "ACTION_DIM", "GRIPPER_ACTION", "GOAL_SLICE",
    "MIRROR_PLANE_Y", "mirror_y", "MUJOCO_STATE_KEY", "check_task", "check_tasks", "check_episode_steps", "GoalVariation", "RecordMujocoState",
    "mujoco_state", "set_mujoco_state", "MetaWorldInfoReader", "goal_variations", "make_gym_env", "make_env",
    "goal_positions", "BatchedMetaWorldEnv", "make_batched_env", "make_multitask_env",
]
