"""rewardpipe's TorchRL transforms: composable on a ``TransformedEnv`` or a replay buffer."""
from transforms.subgoal_reward import SubgoalReward
from transforms.task_onehot import TaskOneHot

__all__ = ["SubgoalReward", "TaskOneHot"]
