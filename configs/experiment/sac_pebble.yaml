# @package _global_
# PEBBLE from scratch: a fresh ensemble trained with Adam on all labels so far, 100 queries in 10 sessions.
defaults:
  - override /learner: sac
name: sac-pebble
reward:
  kind: preference
  preference: {path: null}
feedback: {budget: 100, queries_per_session: 10, every_frames: 5000, method: disagreement, update: train}
