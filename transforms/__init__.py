"""rewardpipe's TorchRL transforms: composable on a ``TransformedEnv`` or a replay buffer."""
from transforms.preference_reward import PreferenceReward
from transforms.subgoal_reward import SubgoalReward
from transforms.task_onehot import TaskOneHot

__all__ = ["PreferenceReward", "SubgoalReward", "TaskOneHot"]
