"""Episodes on disk: collecting them with TorchRL's Collector, and reading them back."""
from pipeline.data.collect import collect_episodes, shard_plan
from pipeline.data.episodes import DatasetError, EpisodeDataset, load_episodes

__all__ = ["collect_episodes", "shard_plan", "DatasetError", "EpisodeDataset", "load_episodes"]
