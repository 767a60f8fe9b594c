# @package _global_
# The progress potential measured on the object's position only (obs dims 4-6): Phi(s) = the fraction of the
# demos' object path that the nearest demonstrated object positions had travelled. On all dims the nearest
# moments follow the hand, and a hand held where the demos end earns most of the potential with the object
# unmoved (README: window-open-v3 seed 2 collected 279 of 300 with the window shut); on the object's dims
# only moving the object pays, and reaching is left to the env's reward. gamma 1 and coef 300 as there.
name: object-progress
reward:
  kind: subgoal
  subgoal: {distance: progress, mode: potential, coef: 300.0, gamma: 1.0, dims: [4, 5, 6]}
  planner: {kind: retrieval, num_demos: 10, horizon: 1, num_neighbours: 10}
