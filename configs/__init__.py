"""Hydra configs of rewardpipe's commands (one YAML per command, its schema in pipeline.config)."""
