"""Online preference feedback during SAC training, as Trainer hooks (PEBBLE's loop, the report's few-shot).

Every ``every_frames`` frames, until the query budget is spent, :class:`FeedbackHook`
runs one feedback session:

1. candidate pairs of ``segment_length``-step segments from the replay buffer's most
   recent ``recent_frames`` transitions, never crossing an episode boundary (segments are
   found by sorting the rows by ``episode`` and ``step_count``, which :class:`EpisodeIndex`
   stores with every transition); with ``prior_episodes`` (the report's prior-policy data:
   clean expert episodes of the task), a ``prior_fraction`` of the pairs set a recent segment
   against a segment of a prior episode, so the labels also say what solving the task looks like
   (and ``num_prior_pairs`` pairs of two prior segments at random times, labelled once at the start
   outside the query budget as the report's prior data carries its own labels, order the way there);
2. the ``queries_per_session`` most informative of them by ``method`` (uniform,
   disagreement or entropy: :func:`~pipeline.preferences.query_selection.select_queries`);
3. labels from the labeler on the env's true rewards of both segments (a simulated
   :class:`~pipeline.preferences.Teacher`, or anything with its ``label`` method), or, with
   ``live`` segments, from a person (:class:`~pipeline.labelling.HumanLabeler`): the pairs
   become a session of the labelling page, rendered from their recorded MuJoCo states
   (:mod:`pipeline.labelling.live`) ahead of the person, and the hook waits for the answers
   (``feedback.human``: timeout, then skip or a fallback teacher);
4. a reward update on every label so far: ``adapt`` (few-shot) re-adapts the meta-init
   with the report's SGD steps (:func:`~pipeline.meta.adapt`), ``train`` (PEBBLE) runs
   Adam epochs of the Bradley-Terry loss on the live model;
5. the whole buffer relabelled with the new model (the env's
   :class:`~transforms.PreferenceReward` forward, in chunks), so the critic learns from
   one reward function.

The live model is the one the env's PreferenceReward holds, so the next env step already
uses the update. The labels, the query count and the schedule are the hook's state,
checkpointed with the run (the replay buffer and the model are saved by the Trainer).
:class:`~pipeline.rl.state_entropy.StateEntropyReward` is PEBBLE's optional unsupervised phase before the first session.
"""
from __future__ import annotations

import copy
import math
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import ReplayBuffer
from torchrl.trainers import Trainer, TrainerHookBase

from pipeline.data.preference_sets import load_task_episodes
from pipeline.envs import MUJOCO_STATE_KEY
from pipeline.meta.algorithms import adapt
from pipeline.preferences.query_selection import QUERY_METHODS, select_queries
from pipeline.rewards.bradley_terry import BradleyTerryLoss, evaluate_reward_model, fit_epoch

__all__ = ["EpisodeIndex", "FeedbackHook", "human_labeler", "labelled_pairs", "UPDATE_RULES", "segment_starts_in", "relabel_buffer", "true_return_accuracy"]

#: What a segment carries to the labeler and the reward update.
SEGMENT_KEYS = ("observation", "action", ("next", "env_reward"))

#: ``adapt``: the report's few-shot SGD steps from the meta-init; ``train``: PEBBLE's Adam epochs.
UPDATE_RULES = ("adapt", "train")


class EpisodeIndex(TrainerHookBase):
    """Writes ``episode`` (int64 ``[..., 1]``), an id unique over the run, into every collected batch.

    Env ``e``'s episode that started at its global step ``t0`` gets id ``t0 * num_envs + e``;
    ``t0`` is the step's global time minus ``step_count``. Global time comes from the
    Trainer's frame count, which checkpoints restore, so ids stay unique across resumes.
    """

    def __init__(self, num_envs: int):
        self.num_envs = num_envs
        self._trainer: Trainer | None = None

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        *envs, steps = batch.shape  # [env, time], or [worker, env, time] across processes
        time = self._trainer.collected_frames // self.num_envs + torch.arange(steps)
        start = time.view(*[1] * len(envs), steps, 1) - batch.get("step_count")
        batch.set("episode", start * self.num_envs + torch.arange(math.prod(envs)).view(*envs, 1, 1))
        return batch

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        pass

    def register(self, trainer: Trainer, name: str = "episode_index") -> None:
        self._trainer = trainer
        trainer.register_op("batch_process", self)


def labelled_pairs(pairs: TensorDictBase, labels: torch.Tensor, keep: torch.Tensor) -> TensorDict:
    """``[P]`` pairs with their labels, as :class:`~pipeline.rewards.bradley_terry.BradleyTerryLoss` reads them."""
    return TensorDict(observation=pairs["observation"], action=pairs["action"], label=labels.float(),
                      weight=keep.float(), batch_size=[len(pairs)])


def segment_starts_in(episode: torch.Tensor, step: torch.Tensor, segment_length: int) -> torch.Tensor:
    """``[S, segment_length]`` row indices of every run of ``segment_length`` consecutive steps of one episode.

    Rows may come in any order (a replay buffer's batches interleave envs).

    Examples:
        >>> episode = torch.tensor([0, 0, 1, 0, 1, 1])
        >>> step = torch.tensor([0, 1, 0, 2, 1, 2])
        >>> segment_starts_in(episode, step, 3)
        tensor([[0, 1, 3],
                [2, 4, 5]])
    """
    episode, step = episode.reshape(-1), step.reshape(-1)
    order = torch.argsort(step, stable=True)
    order = order[torch.argsort(episode[order], stable=True)]
    if len(order) < segment_length:
        return torch.zeros(0, segment_length, dtype=torch.long)
    windows = order.unfold(0, segment_length, 1)  # [S, k] candidate runs in sorted order
    same = episode[windows[:, -1]] == episode[windows[:, 0]]
    consecutive = step[windows[:, -1]] - step[windows[:, 0]] == segment_length - 1
    return windows[same & consecutive]


@torch.no_grad()
def relabel_buffer(buffer: ReplayBuffer, reward, chunk_size: int = 65536) -> None:
    """Recompute ``("next", "reward")`` of every stored transition with ``reward`` (a PreferenceReward), in place."""
    storage = buffer.storage
    for index in torch.arange(len(buffer)).split(chunk_size):
        chunk = storage.get(index)
        storage.set(index, reward(chunk), set_cursor=False)


def human_labeler(cfg):
    """``(HumanLabeler, LiveSegments)`` of ``cfg.feedback.human``: the labelling page, started, its URL printed."""
    from pipeline.labelling import AnswerLog, HumanLabeler, LabelServer, RenderSettings
    from pipeline.labelling.live import LiveSegments, StateRenderer
    from pipeline.preferences import make_teacher

    human = cfg.feedback.human
    live = LiveSegments(StateRenderer(cfg.env.task, RenderSettings(human.width, human.height, human.camera,
                                                                   human.frame_stride)))
    log = AnswerLog(human.answers or f"{cfg.run_dir}/answers.jsonl")
    server = LabelServer(log, human.host, human.port, human.fps, human.render_ahead).start()
    print(f"feedback sessions of {cfg.env.task} are labelled at {server.url} (answers: {log.path}); training waits "
          f"up to {human.timeout_s:g} s per session (then on_timeout={human.on_timeout})", flush=True)
    fallback = make_teacher(human.fallback_teacher) if human.on_timeout == "teacher" else None
    return HumanLabeler(server, live, human.timeout_s, human.on_timeout, fallback, side_seed=cfg.seed), live


def true_return_accuracy(model, pairs: TensorDictBase) -> float:
    """How often ``model``'s members prefer the segment of the larger true return, over ``[P]`` pairs of segments.

    A measurement, not feedback: the pairs are a session's unchosen candidates (the agent's recent
    segments), scored against the env's rewards the buffer keeps, so it says how well the learned
    reward ranks what the agent does now; no label is spent and no random number drawn. Pairs of
    equal return are left out, as in the loss's ``accuracy``.
    """
    returns = pairs.get(("next", "env_reward")).squeeze(-1).sum(-1)  # [P, 2]
    truth = (returns[:, 0] > returns[:, 1]).float() + 0.5 * (returns[:, 0] == returns[:, 1]).float()
    scored = TensorDict(observation=pairs["observation"], action=pairs["action"], label=truth,
                        weight=torch.ones(len(truth)), batch_size=[len(truth)])
    return evaluate_reward_model(model, scored)["accuracy"].item()


class FeedbackHook(TrainerHookBase):
    """One feedback session every ``every_frames`` frames from ``start_frame`` on, until ``budget`` queries.

    Args:
        buffer (ReplayBuffer): SAC's buffer, holding ``observation``, ``action``, ``episode``,
            ``step_count`` and ``("next", "env_reward")``.
        reward (PreferenceReward): the env's learned-reward transform; its ``reward_model``
            (an ensemble) is updated in place.
        labeler: ``label(rewards_pair [P, 2, k], generator=...) -> (labels [P], keep [P])``,
            e.g. a :class:`~pipeline.preferences.Teacher`.
        update (str): one of :data:`UPDATE_RULES`.
        every_frames (int): frames between sessions.
        start_frame (int): frames before the first session.
        queries_per_session (int): queries labelled per session (the last one may get fewer).
        budget (int): total queries, ``>= queries_per_session``.
        method (str): one of :data:`~pipeline.preferences.query_selection.QUERY_METHODS`.
        segment_length (int): steps per segment (25, the report's).
        num_candidates (int): candidate pairs drawn per session, ``>= queries_per_session``.
        recent_frames (int): the newest transitions segments are drawn from.
        adapt_steps, adapt_lr: the ``adapt`` rule's SGD steps and step size.
        epochs, batch_size, lr: the ``train`` rule's Adam epochs, pairs per step, step size.
        reward_std (float, optional): after each update, the reward's ``scale`` and ``loc`` are set so that
            the learned reward has mean 0 and this standard deviation over the replay buffer (a
            Bradley-Terry model is fit up to its scale, which SAC's entropy bonus is not). ``None``
            keeps the ``scale`` and ``loc`` the reward was built with. Defaults to ``None``.
        prior_episodes (TensorDict, optional): ``[E, T]`` episodes of a prior policy on the task
            (``observation``, ``action``, ``("next", "env_reward")``), e.g. a preference set's
            ``valid_prior`` split; ``None``: every segment is the agent's. Defaults to ``None``.
        prior_fraction (float): with ``prior_episodes``, the fraction of candidate pairs whose second
            segment is a prior episode's. Defaults to 0.5.
        num_prior_pairs (int): with ``prior_episodes``, pairs of two prior segments (random episodes and
            times) labelled by the labeler when the hook is built, outside the budget, and fit in every
            update beside the queries: the expert's own progress, earlier against later. Defaults to 0.
        seed (int): seeds candidates, uniform selection, noisy teachers and minibatches.
        live (LiveSegments, optional): for a labeler that shows the segments (``label(..., queries=)``,
            :class:`~pipeline.labelling.HumanLabeler`); the buffer must then hold ``mujoco_state``.
        n_step (NStepTargets, optional): the run's n-step targets (``loss.n_steps > 1``), whose stored sums
            are summed again after each relabel (:meth:`~pipeline.rl.n_step.NStepTargets.resum`).
        expert_buffer (ReplayBuffer, optional): expert episodes kept apart from ``buffer``
            (``buffer.expert_fraction``), relabelled (and summed again) with it; never a source of queries.
    """

    def __init__(
        self,
        buffer: ReplayBuffer,
        reward,
        labeler,
        *,
        update: str,
        every_frames: int,
        start_frame: int,
        queries_per_session: int,
        budget: int,
        method: str,
        segment_length: int = 25,
        num_candidates: int = 100,
        recent_frames: int = 10_000,
        adapt_steps: int = 10,
        adapt_lr: float = 0.01,
        epochs: int = 50,
        batch_size: int = 128,
        lr: float = 3e-4,
        reward_std: float | None = None,
        prior_episodes: TensorDictBase | None = None,
        prior_fraction: float = 0.5,
        num_prior_pairs: int = 0,
        seed: int = 0,
        live=None,
        n_step=None,
        expert_buffer: ReplayBuffer | None = None,
    ):
        if update not in UPDATE_RULES:
            raise ValueError(f"update must be one of {', '.join(UPDATE_RULES)}, got {update!r}")
        if method not in QUERY_METHODS:
            raise ValueError(f"method must be one of {', '.join(QUERY_METHODS)}, got {method!r}")
        if not 1 <= queries_per_session <= budget:
            raise ValueError(
                f"the query budget ({budget}) must hold at least one session of queries_per_session={queries_per_session}"
            )
        if num_candidates < queries_per_session:
            raise ValueError(f"num_candidates={num_candidates} must be >= queries_per_session={queries_per_session}")
        if reward_std is not None and not reward_std > 0:
            raise ValueError(f"reward_std must be None or > 0, got {reward_std}")
        if not 0.0 < prior_fraction <= 1.0:
            raise ValueError(f"prior_fraction must be in (0, 1], got {prior_fraction}")
        if num_prior_pairs < 0 or (num_prior_pairs and prior_episodes is None):
            raise ValueError(f"num_prior_pairs={num_prior_pairs} needs prior_episodes and must be >= 0")
        if prior_episodes is not None and live is not None:
            raise ValueError("prior_episodes cannot be shown to a person: their segments hold no MuJoCo states to render")
        if prior_episodes is not None and prior_episodes.shape[-1] < segment_length:
            raise ValueError(f"prior episodes of {prior_episodes.shape[-1]} steps are shorter than segment_length={segment_length}")
        if not callable(getattr(labeler, "label", None)):
            raise ValueError(f"the labeler must have a label(rewards_pair) method, got {type(labeler).__name__}")
        self.buffer, self.reward, self.labeler, self.live, self.n_step = buffer, reward, labeler, live, n_step
        self.expert_buffer = expert_buffer
        self.model = reward.reward_model
        self.init_model = copy.deepcopy(self.model) if update == "adapt" else None  # the meta-init, kept fixed
        self.update, self.method = update, method
        self.every_frames, self.queries_per_session, self.budget = every_frames, queries_per_session, budget
        self.segment_length, self.num_candidates, self.recent_frames = segment_length, num_candidates, recent_frames
        self.adapt_steps, self.adapt_lr = adapt_steps, adapt_lr
        self.epochs, self.batch_size, self.lr = epochs, batch_size, lr
        self.reward_std = reward_std
        self.prior_episodes = None if prior_episodes is None else prior_episodes.select(*SEGMENT_KEYS)
        self.prior_pairs = 0 if prior_episodes is None else max(1, round(prior_fraction * num_candidates))
        self.generator = torch.Generator().manual_seed(seed)
        self.next_frame = start_frame
        self.sessions = 0
        obs_dim, action_dim = self.model.architecture.obs_dim, self.model.architecture.action_dim
        self.labelled = TensorDict(
            observation=torch.zeros(0, 2, segment_length, obs_dim),
            action=torch.zeros(0, 2, segment_length, action_dim),
            label=torch.zeros(0),
            weight=torch.zeros(0),
            batch_size=[0],
        )
        self.prior_labelled = self.labelled[:0]
        if num_prior_pairs:  # drawn before anything else: a resumed run draws the same pairs
            pairs = self.prior_segments(2 * num_prior_pairs).reshape(num_prior_pairs, 2, segment_length)
            self.prior_labelled = labelled_pairs(pairs, *self.ask(pairs))
        self._trainer: Trainer | None = None

    @staticmethod
    def check_config(cfg) -> None:
        """One-line errors for a ``feedback`` section (configs/train_sac.yaml) the hook cannot run, before any work."""
        from pipeline.preferences import TEACHER_PRESETS

        fb, init_frames = cfg.feedback, cfg.collector.init_random_frames
        for name, low in (("budget", 0), ("unsupervised_frames", 0), ("entropy_k", 1)):
            if getattr(fb, name) < low:
                raise ValueError(f"feedback.{name} must be >= {low}, got {getattr(fb, name)}")
        if fb.method not in QUERY_METHODS or fb.update not in UPDATE_RULES:
            name, choices = ("method", QUERY_METHODS) if fb.method not in QUERY_METHODS else ("update", UPDATE_RULES)
            raise ValueError(f"feedback.{name} must be one of {', '.join(choices)}, got {getattr(fb, name)!r}")
        if fb.budget and fb.unsupervised_frames and fb.start_frame < init_frames + fb.unsupervised_frames:
            raise ValueError(f"feedback.start_frame={fb.start_frame} falls in the unsupervised phase; the first session "
                             f"comes after collector.init_random_frames + feedback.unsupervised_frames = "
                             f"{init_frames + fb.unsupervised_frames}")
        if not fb.budget:
            return
        if cfg.reward.kind != "preference":
            raise ValueError(f"feedback.budget={fb.budget} needs reward.kind=preference (a reward model to update), "
                             f"got {cfg.reward.kind!r}")
        if fb.queries_per_session < 1:
            raise ValueError(f"feedback.queries_per_session must be >= 1, got {fb.queries_per_session}")
        if fb.budget < fb.queries_per_session:
            raise ValueError(f"feedback.budget={fb.budget} is below one session of "
                             f"feedback.queries_per_session={fb.queries_per_session}")
        if fb.teacher != "human" and fb.teacher not in TEACHER_PRESETS:
            raise ValueError(f"feedback.teacher must name a simulated teacher ({', '.join(TEACHER_PRESETS)}) "
                             f"or be human (a person in the browser), got {fb.teacher!r}")
        if fb.teacher == "human":
            from pipeline.labelling.session import check_human_config

            check_human_config(fb.human, cfg.env.task)
        if fb.update == "adapt" and not cfg.reward.preference.path:
            raise ValueError("feedback.update=adapt adapts a meta-init: set reward.preference.path to a "
                             "reward_ensemble.safetensors from rewardpipe pretrain (or use feedback.update=train)")
        for name in ("every_frames", "segment_length", "num_candidates", "adapt_steps", "epochs", "batch_size"):
            if getattr(fb, name) < 1:
                raise ValueError(f"feedback.{name} must be >= 1, got {getattr(fb, name)}")
        if fb.start_frame < 0:
            raise ValueError(f"feedback.start_frame must be >= 0, got {fb.start_frame}")
        if fb.segment_length > cfg.env.max_episode_steps:
            raise ValueError(f"feedback.segment_length={fb.segment_length} exceeds env.max_episode_steps={cfg.env.max_episode_steps}")
        if fb.num_candidates < fb.queries_per_session:
            raise ValueError(f"feedback.num_candidates={fb.num_candidates} must be >= "
                             f"feedback.queries_per_session={fb.queries_per_session}")
        if fb.recent_frames < fb.segment_length:
            raise ValueError(f"feedback.recent_frames={fb.recent_frames} must be >= feedback.segment_length={fb.segment_length}")
        for name in ("adapt_lr", "lr"):
            if not getattr(fb, name) > 0:
                raise ValueError(f"feedback.{name} must be > 0, got {getattr(fb, name)}")
        if fb.reward_std is not None and not fb.reward_std > 0:
            raise ValueError(f"feedback.reward_std must be null or > 0, got {fb.reward_std}")
        if not 0.0 < fb.prior_fraction <= 1.0:
            raise ValueError(f"feedback.prior_fraction must be in (0, 1], got {fb.prior_fraction}")
        if fb.num_prior_pairs < 0 or (fb.num_prior_pairs and not fb.prior_set):
            raise ValueError(f"feedback.num_prior_pairs={fb.num_prior_pairs} must be >= 0 and needs feedback.prior_set "
                             f"(the expert episodes its pairs are drawn from)")
        if fb.prior_set and fb.teacher == "human":
            raise ValueError("feedback.prior_set needs a simulated teacher: prior segments hold no MuJoCo states to show a person")

    @classmethod
    def from_config(cls, cfg, buffer: ReplayBuffer, reward, n_step=None, expert_buffer=None) -> FeedbackHook:
        """The hook of a :class:`~pipeline.config.TrainSACConfig`'s ``feedback`` section (``n_step``: its n-step sums;
        ``expert_buffer``: the run's expert episodes kept apart, relabelled with the buffer)."""
        from pipeline.preferences import make_teacher

        fb = cfg.feedback
        labeler, live = (human_labeler(cfg) if fb.teacher == "human" else (make_teacher(fb.teacher), None))
        prior = None
        if fb.prior_set:
            prior = load_task_episodes(fb.prior_set, "valid_prior", cfg.env.task)
            prior.rename_key_(("next", "reward"), ("next", "env_reward"))  # the set keeps the env's reward as reward
        return cls(
            buffer, reward, labeler, live=live, update=fb.update, every_frames=fb.every_frames,
            start_frame=fb.start_frame, queries_per_session=fb.queries_per_session, budget=fb.budget,
            method=fb.method, segment_length=fb.segment_length, num_candidates=fb.num_candidates,
            recent_frames=fb.recent_frames, adapt_steps=fb.adapt_steps, adapt_lr=fb.adapt_lr, epochs=fb.epochs,
            batch_size=fb.batch_size, lr=fb.lr, reward_std=fb.reward_std, prior_episodes=prior,
            prior_fraction=fb.prior_fraction, num_prior_pairs=fb.num_prior_pairs, seed=cfg.seed, n_step=n_step,
            expert_buffer=expert_buffer,
        )

    @property
    def queries_used(self) -> int:
        return len(self.labelled)

    def candidates(self) -> TensorDictBase | None:
        """``num_candidates`` random pairs of recent segments, ``[C]`` of ``[2, k, ...]`` entries; ``None`` if too few.

        ``from_prior`` ``[C]`` marks the last ``prior_pairs`` pairs, whose second segment is a prior episode's.
        """
        capacity, size = self.buffer.storage.max_size, len(self.buffer)
        recent = min(self.recent_frames, size)
        rows = (self.buffer.write_count - recent + torch.arange(recent)) % capacity
        stored = self.buffer.storage.get(rows)
        runs = segment_starts_in(stored["episode"], stored["step_count"], self.segment_length)
        if len(runs) < 2:
            return None
        picks = torch.randint(len(runs), (self.num_candidates, 2), generator=self.generator)
        segments = self.buffer.storage.get(rows[runs[picks]].reshape(-1))
        shown = ("episode", "step_count", MUJOCO_STATE_KEY) if self.live is not None else ()
        segments = segments.select(*SEGMENT_KEYS, *shown)
        segments = segments.reshape(self.num_candidates, 2, self.segment_length)
        from_prior = torch.zeros(self.num_candidates, dtype=torch.bool)
        if self.prior_pairs:
            segments[-self.prior_pairs:, 1] = self.prior_segments(self.prior_pairs)
            from_prior[-self.prior_pairs:] = True
        segments.batch_size = [self.num_candidates]  # pairs, as BradleyTerryLoss reads them
        segments.set("from_prior", from_prior)
        return segments

    def prior_segments(self, count: int) -> TensorDictBase:
        """``count`` random ``[k]`` segments of the prior episodes, ``[count, k]``."""
        episodes, steps = self.prior_episodes.shape
        episode = torch.randint(episodes, (count, 1), generator=self.generator)
        start = torch.randint(steps - self.segment_length + 1, (count, 1), generator=self.generator)
        return self.prior_episodes[episode, start + torch.arange(self.segment_length)]

    def ask(self, segments: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """The labeler's ``(labels, keep)`` for ``[P]`` pairs: the one call a human labeler replaces."""
        rewards = segments.get(("next", "env_reward")).squeeze(-1)  # [P, 2, k]
        if self.live is None:
            return self.labeler.label(rewards, generator=self.generator)
        return self.labeler.label(rewards, generator=self.generator, queries=self.live.queries(segments))

    def update_reward(self) -> None:
        """Fit the live model to every label so far (``adapt``: from the meta-init; ``train``: Adam epochs)."""
        labelled = torch.cat([self.prior_labelled, self.labelled])
        if self.update == "adapt":
            adapted = adapt(self.init_model, labelled, self.adapt_steps, self.adapt_lr)
            self.model.load_state_dict(adapted.state_dict())
            return
        loss_fn = BradleyTerryLoss(self.model)
        optimizer = torch.optim.Adam(self.model.parameters(), lr=self.lr)
        for _ in range(self.epochs):
            fit_epoch(loss_fn, optimizer, labelled, self.batch_size, self.generator)

    def standardise_reward(self, chunk_size: int = 65536) -> None:
        """Set the reward's ``scale`` and ``loc`` so that its values over the buffer have mean 0 and std ``reward_std``."""
        storage, total, squares, count = self.buffer.storage, 0.0, 0.0, 0
        for index in torch.arange(len(self.buffer)).split(chunk_size):
            chunk = storage.get(index)
            raw = self.model.mean(chunk["observation"], chunk["action"]).detach().double()
            total, squares, count = total + raw.sum().item(), squares + raw.square().sum().item(), count + raw.numel()
        mean = total / count
        std = math.sqrt(max(squares / count - mean**2, 0.0))
        self.reward.scale = self.reward_std / max(std, 1e-8)
        self.reward.loc = -self.reward.scale * mean

    def session(self) -> dict[str, float] | None:
        """Ask, label, update the reward, relabel the buffer; the session's metrics (``None`` if no segments yet)."""
        candidates = self.candidates()
        if candidates is None:
            return None
        wanted = min(self.queries_per_session, self.budget - self.queries_used)
        picked = select_queries(self.model, candidates, wanted, self.method, self.generator)
        chosen = candidates[picked]
        self.labelled = torch.cat([self.labelled, labelled_pairs(chosen, *self.ask(chosen))])
        self.update_reward()
        if self.reward_std is not None:
            self.standardise_reward()
        for stored in (self.buffer, self.expert_buffer):
            if stored is not None:
                relabel_buffer(stored, self.reward)
                if self.n_step is not None:
                    self.n_step.resum(stored)
        self.sessions += 1
        fit = evaluate_reward_model(self.model, self.labelled)
        unchosen = torch.ones(len(candidates), dtype=torch.bool)
        unchosen[picked] = False
        return {
            "feedback/queries": self.queries_used,
            "feedback/sessions": self.sessions,
            "feedback/label_accuracy": fit["accuracy"].item(),  # the model's agreement with every label so far
            "feedback/prior_queries": int(chosen["from_prior"].sum()),  # this session's queries against a prior segment
            "feedback/true_return_accuracy": true_return_accuracy(self.model, candidates[unchosen & ~candidates["from_prior"]]),
        }

    def __call__(self, batch: TensorDictBase) -> dict[str, float] | None:
        frames = self._trainer.collected_frames
        if frames < self.next_frame or self.queries_used >= self.budget:
            return None
        out = self.session()
        if out is not None:  # else retried after the next batch, once segments exist
            self.next_frame = (frames // self.every_frames + 1) * self.every_frames
        return out

    def state_dict(self) -> dict[str, Any]:
        return {
            "next_frame": self.next_frame,
            "sessions": self.sessions,
            "generator": self.generator.get_state(),
            "labelled": self.labelled.to_dict(),
            "reward_model": self.model.state_dict(),
            "reward_affine": torch.tensor([self.reward.scale, self.reward.loc], dtype=torch.float64),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.next_frame, self.sessions = int(state_dict["next_frame"]), int(state_dict["sessions"])
        self.generator.set_state(state_dict["generator"])
        self.labelled = TensorDict(state_dict["labelled"], batch_size=[len(state_dict["labelled"]["label"])])
        self.model.load_state_dict(state_dict["reward_model"])
        if "reward_affine" in state_dict:  # checkpoints from before reward_std hold the config's scale and loc
            self.reward.scale, self.reward.loc = (float(value) for value in state_dict["reward_affine"])

    def register(self, trainer: Trainer, name: str = "feedback") -> None:
        self._trainer = trainer
        trainer.register_op("post_steps_log", self)
        trainer.register_module(name, self)
