# @package _global_
# Progress along the demos as a potential: Phi(s) = the fraction of its demo's path that the nearest
# demonstrated moments had travelled (pipeline/planners/retrieval.py), shaping r + coef*(Phi' - Phi).
# gamma 1: the shaping telescopes to coef*(Phi_end - Phi_start) per episode and holding a reached state
# costs nothing (with the learner's 0.99 it costs coef*0.01*Phi per step: on window-open at 51,200
# frames coef 100 then learned nothing in 2 seeds, coef 1000 less). coef 300: the whole demo path is
# worth 300, against up to 10 per step of the env's reward.
name: progress-potential
reward:
  kind: subgoal
  subgoal: {distance: progress, mode: potential, coef: 300.0, gamma: 1.0, dims: null}  # all dims that vary
  planner: {kind: retrieval, num_demos: 10, horizon: 1, num_neighbours: 10}
