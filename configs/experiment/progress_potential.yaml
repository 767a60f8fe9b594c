# @package _global_
# Progress along the demos as a potential: Phi(s) = the fraction of its demo's path that the nearest
# demonstrated moments had travelled (pipeline/planners/retrieval.py), shaping r + coef*(gamma*Phi' - Phi).
name: progress-potential
reward:
  kind: subgoal
  subgoal: {distance: progress, mode: potential, coef: 100.0}
  planner: {kind: retrieval, num_demos: 10, horizon: 1, num_neighbours: 10}
