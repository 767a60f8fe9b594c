"""rewardpipe's TorchRL transforms: composable on a ``TransformedEnv`` or a replay buffer."""
from transforms.batch_relabel import BatchRelabel
from transforms.pinned_action import PinnedAction
from transforms.preference_reward import PreferenceReward
from transforms.return_scaling import ReturnScaling
from transforms.reward_relabel import RewardRelabel
from transforms.subgoal_reward import SubgoalReward
from transforms.task_onehot import TaskOneHot

__all__ = ["BatchRelabel", "PinnedAction", "PreferenceReward", "ReturnScaling", "RewardRelabel", "SubgoalReward", "TaskOneHot"]
