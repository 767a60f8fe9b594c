"""Episodes on disk: collecting them with TorchRL's Collector, reading them back, and report 003's sets."""
from pipeline.data.collect import collect_episodes, shard_plan
from pipeline.data.episodes import DatasetError, EpisodeDataset, load_episodes
from pipeline.data.preference_sets import PreferenceSetRecipe, load_task_episodes
from pipeline.data.set_build import build_preference_set

__all__ = [
    "collect_episodes",
    "shard_plan",
    "DatasetError",
    "EpisodeDataset",
    "load_episodes",
    "PreferenceSetRecipe",
    "build_preference_set",
    "load_task_episodes",
]
