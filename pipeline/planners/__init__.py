"""Expert path planners: a history of states in, the next ``k`` states out (states only).

- :class:`MeanPath`: the report's expected next state, averaged over demos aligned by state;
- :class:`Retrieval`: the successors of the nearest demonstrated moments (working memory);
- :class:`SequenceModel`: an MLP trained on state sequences of one or several tasks.
"""
from pipeline.planners.base import DemoPlanner, Planner, demo_statistics, episode_states
from pipeline.planners.mean_path import MeanPath
from pipeline.planners.retrieval import Retrieval
from pipeline.planners.sequence_model import SequenceModel

__all__ = [
    "Planner",
    "DemoPlanner",
    "MeanPath",
    "Retrieval",
    "SequenceModel",
    "episode_states",
    "demo_statistics",
]
