"""Reward from an expert path planner's predicted subgoals (report 000)."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase

from pipeline.planners.base import Planner
from transforms.reward_relabel import RewardRelabel

__all__ = ["SubgoalReward"]

DISTANCES = ("cosine", "mse", "progress")
MODES = ("add", "replace", "potential")
WEIGHTINGS = ("uniform", "discounted")
MSE_SIGNS = ("negative", "report")


def _choice(name: str, value: str, allowed: Sequence[str]) -> str:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
    return value


def _dims_index(dims: Sequence[int] | slice | None, state_dim: int) -> torch.Tensor | None:
    """``dims`` as a long index tensor over ``state_dim`` dimensions (``None`` keeps all)."""
    if dims is None:
        return None
    index = list(range(state_dim))[dims] if isinstance(dims, slice) else list(dims)
    if not index or any(isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < state_dim for i in index):
        raise ValueError(
            f"dims must select at least one of the {state_dim} state dimensions by int index or slice, got {dims!r}"
        )
    return torch.tensor(index)


class SubgoalReward(RewardRelabel):
    """Rewards the agent for reaching the states an expert path planner predicts next.

    At step ``t`` the planner reads the last ``H`` observations (ending in ``s_t``, kept under
    ``history_key``) and predicts ``k`` subgoals ``s̄_{t+1}, ..., s̄_{t+k}``; once the env
    has stepped, the next observation ``s_{t+1}`` is compared with each of them and the
    similarities are averaged with ``weights``:

    ``Φ_{t+1} = Σ_j w_j sim(P(s_{t+1}), P(s̄_{t+j}))``, ``P`` = optional normalisation by the
    planner's demo statistics, then the chosen ``dims``;
    ``sim`` = cosine similarity, or ``-MSE`` (``mse_sign="report"``: the report's ``+MSE``,
    which rewards moving *away* from the subgoal). ``w_j`` is ``1/k`` (``uniform``) or
    ``γ_w^j`` normalised to sum 1 (``discounted``).

    ``distance="progress"`` measures something else: ``Φ_{t+1}`` is how far along the demos
    ``s_{t+1}`` is, the planner's :meth:`~pipeline.planners.Retrieval.progress` (the fraction
    of its demo's path travelled by the nearest demonstrated moments, in ``[0, 1]``), with no
    subgoal compared. It needs a planner with ``progress`` and ``H = 1``; ``normalize`` does not
    apply (the planner searches its own normalised space) and ``dims`` picks the coordinates
    searched and measured (the planner's ``on_dims``; ``None``: all that vary). With ``potential``
    and ``gamma=1`` it pays ``coef (Φ_end - Φ_0)`` per episode, ``coef`` in all for going from a
    demo's start to its end, and nothing for holding a state; Ng et al.'s guarantee that the
    optimal policies stay those of the env's reward needs ``gamma`` = the learner's discount.

    The reward written to ``("next", reward_key)`` is, with ``r`` the env's reward:

    - ``add``: ``r + coef Φ_{t+1}`` (the report);
    - ``replace``: ``coef Φ_{t+1}`` (no env reward at all);
    - ``potential``: ``r + coef (γ Φ_{t+1} - Φ_t)`` (Ng et al., 1999), ``Φ_0 = 0`` at reset
      and ``Φ = 0`` at terminated states; ``Φ_{t+1}`` depends on ``(s_{t-H+1}, ..., s_{t+1})``,
      so the shaping leaves optimal policies unchanged for the MDP whose state is that window.

    ``r`` is kept as ``env_reward_key`` and ``Φ_{t+1}`` as ``similarity_key`` (both in the
    observation spec, so ``env.reward_key`` stays unique; at reset both are 0). The history is
    filled with the first observation at reset; with a partial reset of a batched env (a
    ``"_reset"`` mask) only the reset entries are refilled, the others keep their history
    (TorchRL merges the reset output under the mask). Put this transform on top of a batched
    env, not inside ``ParallelEnv`` workers: the planner then runs once per step on the
    whole batch.

    What works, measured on ``drawer-open-v3`` (10 scripted-expert demos as the planner's
    data; similarity of 5 held-out expert and 5 uniform-random episodes of 500 steps; "AUC"
    is the chance that an expert step scores above a random one):

    - the report's raw 39-d cosine is near 1 everywhere (MeanPath: expert median 0.998,
      random 0.992, 55% of random steps above 0.99), so ``add`` mostly adds a constant;
    - :class:`~pipeline.planners.MeanPath` averages demos whose drawers lie up to 19 cm apart:
      its subgoal lies between them, 5-7 cm from the expert's next state (a step is < 1 cm).
      Normalised, the expert then scores *below* random (cosine AUC 0.23-0.26, for any ``dims``,
      ``H`` or ``k``); ``time_window=50`` restores the order (normalised hand+object -MSE AUC 0.93);
    - :class:`~pipeline.planners.Retrieval` of the 10 nearest demo states predicts within
      0.7 cm and separates cleanly: normalised cosine AUC 0.995 (expert p5 0.997, random
      median 0.95), normalised -MSE on hand and object ``dims=[0, 1, 2, 4, 5, 6]`` AUC 0.995
      (expert mean -0.003, random -0.49).

    So: a planner that does not blur across goal variations (Retrieval, or MeanPath with a
    time window), ``normalize=True``, and -MSE (or cosine) on the hand and object dims.

    Args:
        planner (Planner): predicts ``[*B, k, D]`` states from ``[*B, H, D]`` histories.
        distance (str, optional): ``"cosine"`` or ``"mse"``. Defaults to ``"cosine"``.
        mode (str, optional): ``"add"``, ``"replace"`` or ``"potential"``. Defaults to ``"add"``.
        coef (float, optional): scale of the subgoal term. Defaults to 1.0.
        num_subgoals (int, optional): ``k``, the first ``k`` of the planner's predictions, in
            ``[1, planner.horizon]``. Defaults to ``planner.horizon``.
        weights (str, optional): ``"uniform"`` or ``"discounted"``. Defaults to ``"uniform"``.
        subgoal_discount (float, optional): ``γ_w`` in ``(0, 1]`` for ``"discounted"``. Defaults to 0.9.
        gamma (float, optional): ``γ`` in ``(0, 1]`` of ``"potential"``; use the learner's
            discount. Defaults to 0.99.
        normalize (bool, optional): standardise states with ``planner.state_mean`` /
            ``planner.state_std`` before comparing. Defaults to ``True``.
        dims (Sequence[int] or slice, optional): state dimensions compared, e.g.
            ``[0, 1, 2, 4, 5, 6]`` for hand and object position. Defaults to ``None`` (all).
        mse_sign (str, optional): ``"negative"`` (``Φ = -MSE``) or ``"report"`` (``Φ = +MSE``).
            Defaults to ``"negative"``.
        observation_key (NestedKey, optional): the state read. Defaults to ``"observation"``.
        reward_key (NestedKey, optional): the reward rewritten. Defaults to ``"reward"``.
        step_key (NestedKey, optional): the step index passed to planners that use it
            (:attr:`Planner.uses_step`). Defaults to ``"step_count"``.
        history_key (NestedKey, optional): where the last ``H`` observations live.
            Defaults to ``"subgoal_history"``.
        similarity_key (NestedKey, optional): where ``Φ`` is written. Defaults to ``"subgoal_similarity"``.
        env_reward_key (NestedKey, optional): where the env's reward is kept. Defaults to ``"env_reward"``.

    Examples:
        >>> from pipeline.envs import make_env
        >>> from pipeline.planners import MeanPath
        >>> demos = torch.randn(3, 20, 39)
        >>> env = make_env("reach-v3").append_transform(SubgoalReward(MeanPath(demos)))
        >>> td = env.rollout(3)
        >>> td["subgoal_history"].shape, td["next", "subgoal_similarity"].shape
        (torch.Size([3, 1, 39]), torch.Size([3, 1]))
        >>> torch.allclose(td["next", "reward"], td["next", "env_reward"] + td["next", "subgoal_similarity"])
        True
    """

    @staticmethod
    def check_args(distance: str = "cosine", mode: str = "add", weights: str = "uniform", mse_sign: str = "negative") -> None:
        """One-line ``ValueError`` for a choice this transform does not know (the config schema asks it too)."""
        for name, value, allowed in (("distance", distance, DISTANCES), ("mode", mode, MODES),
                                     ("weights", weights, WEIGHTINGS), ("mse_sign", mse_sign, MSE_SIGNS)):
            _choice(name, value, allowed)

    def __init__(
        self,
        planner: Planner,
        distance: str = "cosine",
        mode: str = "add",
        coef: float = 1.0,
        num_subgoals: int | None = None,
        weights: str = "uniform",
        subgoal_discount: float = 0.9,
        gamma: float = 0.99,
        normalize: bool = True,
        dims: Sequence[int] | slice | None = None,
        mse_sign: str = "negative",
        observation_key: NestedKey = "observation",
        reward_key: NestedKey = "reward",
        step_key: NestedKey = "step_count",
        history_key: NestedKey = "subgoal_history",
        similarity_key: NestedKey = "subgoal_similarity",
        env_reward_key: NestedKey = "env_reward",
    ):
        if not isinstance(planner, Planner):
            raise ValueError(f"planner must be a pipeline.planners.Planner, got {type(planner).__name__}")
        self.check_args(distance=distance, mode=mode, weights=weights, mse_sign=mse_sign)
        self.distance, self.mode, self.weighting, self.mse_sign = distance, mode, weights, mse_sign
        num_subgoals = planner.horizon if num_subgoals is None else num_subgoals
        valid_int = isinstance(num_subgoals, int) and not isinstance(num_subgoals, bool)
        if not valid_int or not 1 <= num_subgoals <= planner.horizon:
            raise ValueError(
                f"num_subgoals must be an int in [1, planner.horizon={planner.horizon}], got {num_subgoals!r}"
            )
        for name, value in (("subgoal_discount", subgoal_discount), ("gamma", gamma)):
            if not 0 < value <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {value}")
        if not torch.isfinite(torch.tensor(float(coef))):
            raise ValueError(f"coef must be a finite number, got {coef}")
        needs = ("progress",) if dims is None else ("progress", "on_dims")
        if distance == "progress" and not (all(callable(getattr(planner, name, None)) for name in needs)
                                           and planner.history_length == 1):
            raise ValueError(f"distance 'progress' needs a planner with {'() and '.join(needs)}() and history_length 1 "
                             f"(e.g. Retrieval), "
                             f"got {type(planner).__name__} with history_length {planner.history_length}")
        in_keys = [observation_key] + ([step_key] if planner.uses_step else [])
        super().__init__(in_keys, [similarity_key, history_key], reward_key=reward_key, env_reward_key=env_reward_key)
        self.planner = planner
        self.num_subgoals = num_subgoals
        self.subgoal_discount = subgoal_discount
        self.coef = float(coef)
        self.gamma = gamma
        self.normalize = normalize
        self.observation_key, self.step_key = observation_key, step_key
        self.history_key, self.similarity_key = history_key, similarity_key
        decay = subgoal_discount if weights == "discounted" else 1.0
        subgoal_weights = decay ** torch.arange(num_subgoals, dtype=torch.float32)
        self.register_buffer("subgoal_weights", subgoal_weights / subgoal_weights.sum())
        self.register_buffer("dims", _dims_index(dims, planner.state_dim), persistent=False)
        # progress on chosen dims reads a planner of its own over them (None: the planner's own search)
        use_own = distance != "progress" or self.dims is None
        self.progress_planner = None if use_own else planner.on_dims(self.dims)

    # ---- the similarity and the reward, shared by the online and offline paths ----

    def _project(self, states: torch.Tensor) -> torch.Tensor:
        if self.normalize:
            states = self.planner.normalize(states)
        return states if self.dims is None else states[..., self.dims]

    def similarity(self, states: torch.Tensor, subgoals: torch.Tensor) -> torch.Tensor:
        """``[*B, 1]`` weighted similarity ``Φ`` of ``[*B, D]`` states to ``[*B, k, D]`` subgoals."""
        states, subgoals = self._project(states).unsqueeze(-2), self._project(subgoals)
        if self.distance == "cosine":
            per_subgoal = torch.nn.functional.cosine_similarity(states, subgoals, dim=-1)
        else:
            mse = (states - subgoals).square().mean(-1)
            per_subgoal = mse if self.mse_sign == "report" else -mse
        if self.num_subgoals == 1:  # the one weight is 1: the weighted sum is per_subgoal itself
            return per_subgoal
        return (per_subgoal * self.subgoal_weights).sum(-1, keepdim=True)

    def potential(self, next_states: torch.Tensor, history: torch.Tensor, step: torch.Tensor | None) -> torch.Tensor:
        """``[*B, 1]`` ``Φ_{t+1}`` of ``[*B, D]`` next states whose ``[*B, H, D]`` history ends at ``s_t``."""
        if self.distance == "progress":
            if self.progress_planner is None:
                return self.planner.progress(next_states.unsqueeze(-2))
            return self.progress_planner.progress(next_states[..., self.dims].unsqueeze(-2))
        return self.similarity(next_states, self.subgoals(history, step))

    @torch.no_grad()
    def subgoals(self, history: torch.Tensor, step: torch.Tensor | None = None) -> torch.Tensor:
        """The first ``num_subgoals`` planner predictions after each ``[*B, H, D]`` history."""
        return self.planner(history, step)[..., : self.num_subgoals, :]

    def _shaped_reward(
        self,
        env_reward: torch.Tensor,
        similarity: torch.Tensor,
        previous_similarity: torch.Tensor | None,
        terminated: torch.Tensor | None,
    ) -> torch.Tensor:
        if self.mode == "add":
            return env_reward + (similarity if self.coef == 1.0 else self.coef * similarity)
        if self.mode == "replace":
            return (self.coef * similarity).to(env_reward.dtype)
        potential = similarity if terminated is None else similarity.masked_fill(terminated, 0.0)
        return env_reward + self.coef * (self.gamma * potential - previous_similarity)

    # ---- online: env.step / env.reset ----

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        history = tensordict.get(self.history_key, None)
        if history is None:
            raise KeyError(f"{self.history_key!r} is missing from the step's input; step from env.reset()'s output")
        observation = next_tensordict.get(self.observation_key)
        step = tensordict.get(self.step_key) if self.planner.uses_step else None
        similarity = self.potential(observation, history, step)
        previous = tensordict.get(self.similarity_key) if self.mode == "potential" else None
        env_reward = self.keep_env_reward(next_tensordict)
        # Ng et al. (1999): the potential of a terminal state is 0, so shaping cannot reward ending.
        reward = self._shaped_reward(env_reward, similarity, previous, next_tensordict.get(self.terminated_key, None))
        next_tensordict.set(self.similarity_key, similarity)
        next_tensordict.set(self.reward_key, reward)
        next_tensordict.set(self.history_key, torch.cat([history[..., 1:, :], observation.unsqueeze(-2)], dim=-2))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # Fills every entry; TorchRL's reset merge then keeps the old values wherever "_reset" is False.
        tensordict_reset = super()._reset(tensordict, tensordict_reset)
        observation = tensordict_reset.get(self.observation_key)
        history_shape = (*observation.shape[:-1], self.planner.history_length, observation.shape[-1])
        tensordict_reset.set(self.history_key, observation.unsqueeze(-2).expand(history_shape).clone())
        tensordict_reset.set(self.similarity_key, observation.new_zeros((*observation.shape[:-1], 1)))
        return tensordict_reset

    # ---- offline: relabel trajectories ----

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel a ``[*B, T]`` trajectory TensorDict (time last) from its observations.

        Rebuilds each step's history from ``observation`` along the time dimension, padding
        with the episode's first observation; an episode starts at ``t = 0`` and after every
        ``("next", done_key)``. So it also relabels the flat samples of a
        ``TensorDictReplayBuffer`` with a ``SliceSampler``, which marks each slice's end as
        done. A slice that starts mid-episode is padded with its own first observation, so its
        first ``H - 1`` histories (and, for ``potential``, its first ``Φ_t``, taken as 0) differ
        from what the env saw. Samples of unrelated transitions cannot be relabelled this way.

        Writes ``("next", env_reward_key)`` (kept if already there, so relabelling twice gives
        the same result), ``("next", similarity_key)`` and ``("next", reward_key)``.
        """
        if tensordict.ndim < 1:
            raise ValueError("forward relabels trajectories: the TensorDict needs a time dimension (its last)")
        observation = tensordict.get(self.observation_key)
        length, state_dim = tensordict.shape[-1], observation.shape[-1]
        next_tensordict = tensordict.get("next")
        done = next_tensordict.get(self.done_key, None)
        starts = torch.zeros(tensordict.shape, dtype=torch.bool, device=observation.device)
        starts[..., 0] = True
        if done is not None:
            starts[..., 1:] |= done[..., :-1, 0]
        times = torch.arange(length, device=observation.device).expand(tensordict.shape)
        episode_start = torch.where(starts, times, 0).cummax(-1).values
        history_length = self.planner.history_length
        offsets = torch.arange(history_length, device=observation.device) - (history_length - 1)
        window = torch.maximum(times[..., None] + offsets, episode_start[..., None])
        index = window.flatten(-2)[..., None].expand(*window.shape[:-2], -1, state_dim)
        history = observation.gather(-2, index).unflatten(-2, window.shape[-2:])
        step = tensordict.get(self.step_key) if self.planner.uses_step else None

        similarity = self.potential(next_tensordict.get(self.observation_key), history, step)
        previous = torch.cat([torch.zeros_like(similarity[..., :1, :]), similarity[..., :-1, :]], dim=-2)
        previous = previous.masked_fill(starts[..., None], 0.0)
        env_reward = self.keep_env_reward(next_tensordict, trajectory=True)
        terminated = next_tensordict.get(self.terminated_key, None)
        next_tensordict.set(self.similarity_key, similarity)
        next_tensordict.set(self.reward_key, self._shaped_reward(env_reward, similarity, previous, terminated))
        return tensordict

    # ---- specs ----

    def check_observation_spec(self, observation_spec: Composite) -> None:
        """One-line ``ValueError`` unless ``observation_spec`` holds the planner's state (and step, if it uses it)."""
        keys = list(observation_spec.keys(True, True))
        if self.observation_key not in keys:
            raise ValueError(
                f"observation key {self.observation_key!r} is not in the env's observation spec (keys: {keys})"
            )
        env_dim = observation_spec[self.observation_key].shape[-1]
        if env_dim != self.planner.state_dim:
            raise ValueError(
                f"planner.state_dim={self.planner.state_dim} differs from the env's "
                f"{self.observation_key!r} dimension {env_dim}"
            )
        if self.planner.uses_step and self.step_key not in keys:
            raise ValueError(
                f"the planner uses the step index but {self.step_key!r} is not in the env's observation spec; "
                "add StepCounter() first"
            )

    def check_env(self, env: EnvBase) -> None:
        """Checks ``env``'s observation spec (:meth:`check_observation_spec`)."""
        self.check_observation_spec(env.observation_spec)

    @property
    def context_steps(self) -> int:
        """``H``: a step's history reads the ``H - 1`` steps before it, and ``potential``'s previous ``Φ`` one more."""
        return self.planner.history_length

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        self.check_observation_spec(observation_spec)
        observation = observation_spec[self.observation_key]
        batch, like = observation_spec.shape, {"dtype": observation.dtype, "device": observation.device}
        history_shape = (*batch, self.planner.history_length, self.planner.state_dim)
        observation_spec[self.history_key] = Unbounded(history_shape, **like)
        observation_spec[self.similarity_key] = Unbounded((*batch, 1), **like)
        return super().transform_observation_spec(observation_spec)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(planner={type(self.planner).__name__}, distance={self.distance}, mode={self.mode}, "
            f"coef={self.coef}, num_subgoals={self.num_subgoals}, weights={self.weighting}, normalize={self.normalize})"
        )
