"""The flagship: a neuro-fuzzy controller trained with DAgger and guarded by heuristics.

DAgger (Ross et al., 2011): train on the paper's demonstrations, run the learner
on fresh random scenarios, ask the expert for the best move at every state the
learner visited (its cost-to-go answers for any state), add those labels to the
data and retrain; repeat. The learner then sees the states its own mistakes lead
to, which plain imitation never shows it. Learner runs are cheap and expert labels
are not, so each round runs the learner on more scenarios than it labels and
labels the runs that failed first.

The two costs of a round, the expert's labels and the retraining, run at once: the
expert labels this round's runs in worker processes while the network retrains on
the labels of the round before (so each learner is one round behind the newest
labels), and each retraining draws at most ``round_samples`` of the aggregated
samples, the newest always among them, so a round's cost does not grow with the data.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field, replace
from multiprocessing.pool import AsyncResult, Pool
from typing import Any, NamedTuple

import numpy as np

from nfarm.control.fuzzy import FuzzySpec
from nfarm.control.heuristics import HEURISTICS, check_heuristics, check_margin
from nfarm.control.network import committee
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.expert.planner import REPLAN_EVERY, Expert
from nfarm.learning.demos import DEFAULT_SAMPLES, Demonstrations, Recording, record_demos, samples_from_runs
from nfarm.learning.train import TrainSettings, train_preset, versions
from nfarm.running.parallel import background_pool, process_map, submit
from nfarm.running.rollout import Trajectories, default_workers, rollout
from nfarm.world.noise import Noise, SensorFilter
from nfarm.world.scenarios import Scenarios, sample_scenarios
from nfarm.world.task import KELLY1996, OUTCOMES, SUCCESS, Task, check_obs

FLAGSHIP = FuzzySpec("flagship", n_sets=15, hidden=256, concentrated=True, defuzzifier="local", members=2, layers=2)
LABEL_HORIZON = 5  # expert labels are its mean move over this many steps
STATES_PER_RUN = 150  # a stalled run adds no more than this many (near-identical) states


@dataclass(frozen=True)
class DaggerSettings:
    """How the flagship is trained; the defaults are ``nfarm train-flagship``'s (alias ``nfarm fit``).

    The first sentence of a field's docstring is the help of its option there (:mod:`nfarm.apps.options`)."""

    spec: FuzzySpec = FLAGSHIP
    initial_samples: int = DEFAULT_SAMPLES
    """Paper-protocol demonstrations the first model is trained on."""
    iterations: int = 26
    """DAgger rounds; 0 is plain imitation of the demonstrations."""
    scenarios_per_iteration: int = 150
    """Learner runs whose states the expert labels in each round."""
    candidates_per_iteration: int = 1000
    """Fresh scenarios the learner runs in each round, its failures labelled first. Its successes are
    labelled after them, up to ``scenarios_per_iteration`` runs."""
    label_every: int = 1
    """The expert labels one in this many of the states a run visited (states one step apart
    get nearly the same label; 2 halves the labels, see docs/flagship.md)."""
    heuristics: tuple[str, ...] = HEURISTICS
    """The safety layers (heuristics) of the deployed controller. The learner collects its states with the
    stateless ones alone (without ``escape``), so DAgger sees, and labels, the cycles it goes round."""
    margin: float = LAYER_SETTINGS.margin
    """The safety margin [m]: the clearance the expert plans with and the controller's layers keep."""
    sensor_filter: bool = True
    """The deployed controller filters its sensors over each run (nfarm.world.noise.SensorFilter). The filter
    averages one still obstacle: in a variant of the task (``train_flagship``'s ``task``) it needs to be
    off where the learner runs with noise (``learner_noise``)."""
    learner_noise: tuple[float, float] | None = None
    """Sensor noise (sigma_theta [rad], sigma_p [m]) of the learner's DAgger runs; the expert labels
    the true states they visited. None: exact sensors."""
    expert_scenarios: int = 300
    """Random scenarios whose expert runs join the first data set (0: the paper's demonstrations only)."""
    first_epochs: int = 100
    epochs: int = 6
    """Passes over each round's training draw (warm-started)."""
    round_samples: int = 80_000
    """Most samples a round trains on: its new labels and a random draw of the older ones (0: all)."""
    polish_epochs: int = 10
    """Final passes over all the data at a third of the learning rate."""
    member_epochs: int = 16
    """Epochs of each further committee member (``spec.members``), trained from scratch on all
    the data, the last quarter at a third of the learning rate."""
    batch_size: int = 256
    lr: float = 3e-3
    learn_centres: bool = False
    """Train the input sets' centres with the network (ANFIS)."""
    seed: int = 0
    """Random seed of the recipe: its scenarios, data draws and training. The k-th of several runs
    (``train_flagship``'s ``runs``) is seeded seed + k."""
    workers: int = field(default_factory=default_workers)

    def training(self, epochs: int, seed: int, lr: float | None = None) -> TrainSettings:
        """The minibatch settings of one training pass of the recipe."""
        return TrainSettings(
            epochs=epochs,
            lr=self.lr if lr is None else lr,
            seed=seed,
            batch_size=self.batch_size,
            learn_centres=self.learn_centres,
        )

    def __post_init__(self) -> None:
        object.__setattr__(self, "heuristics", check_heuristics(tuple(self.heuristics)))
        object.__setattr__(self, "margin", check_margin(self.margin))
        counts = (
            self.iterations,
            self.scenarios_per_iteration - 1,
            self.initial_samples - 1,
            self.round_samples,
            self.label_every - 1,
        )
        if min(counts) < 0:
            raise ValueError(
                "iterations >= 0, scenarios_per_iteration >= 1, initial_samples >= 1, round_samples >= 0 and "
                "label_every >= 1 are needed"
            )
        if self.candidates_per_iteration < self.scenarios_per_iteration:
            raise ValueError("candidates_per_iteration must be at least scenarios_per_iteration")


@dataclass(frozen=True)
class DaggerReport:
    rounds: list[dict[str, Any]]
    """Per round: labels added, data size, the learner's success on that round's scenarios."""
    expert_labels: int
    seconds: float
    data: DaggerData | None = None
    """The aggregated data set with the runs it came from (``train_flagship(keep_data=True)``)."""


@dataclass(frozen=True)
class LabelledRun:
    """One run some of whose states DAgger trained on, with the labels it trained on there."""

    source: str
    """``demonstration`` (the paper's protocol), ``expert`` (its runs from random starts) or ``learner``
    (a DAgger round's run of the learner, labelled by the expert)."""
    round: int
    """The DAgger round that labelled it; 0 for the first data set."""
    policy: str
    """Whose run it is (the expert's, or the learner's)."""
    scenario: Scenarios
    """The run's scenario (one)."""
    thetas: np.ndarray
    """Every configuration the run visited, theta(0) first, (T + 1, 3)."""
    outcome: int
    steps: np.ndarray
    """The steps (indices into ``thetas[:-1]``, increasing) whose states are training samples."""
    labels: np.ndarray
    """The action trained on at each of those states, (len(steps), 3): the move made in a demonstration, the
    mean of the expert's next ``LABEL_HORIZON`` moves in its own run, the expert's label in a learner's run."""

    @property
    def outcome_name(self) -> str:
        return OUTCOMES[self.outcome]


@dataclass(frozen=True)
class DaggerData:
    """The data DAgger trained on (its final aggregated set, in order) and the runs it came from."""

    samples: Demonstrations
    """The samples; ``samples.episode`` indexes ``runs``."""
    runs: tuple[LabelledRun, ...]

    @staticmethod
    def join(parts: list[DaggerData]) -> DaggerData:
        """The data of several DAgger runs (``train_flagship``'s ``runs``), one after another."""
        offsets = np.cumsum([0] + [len(part.runs) for part in parts[:-1]])
        first = parts[0].samples.settings
        sources = {name: sum(part.samples.settings["sources"][name] for part in parts) for name in first["sources"]}
        samples = Demonstrations(
            np.concatenate([part.samples.obs for part in parts]),
            np.concatenate([part.samples.actions for part in parts]),
            np.concatenate([part.samples.episode + offset for part, offset in zip(parts, offsets, strict=True)]),
            {
                **first,
                "samples": sum(len(part.samples) for part in parts),
                "runs": sum(len(part.runs) for part in parts),
                "sources": sources,
                "dagger_runs": [part.samples.settings["dagger"]["seed"] for part in parts],
            },
        )
        return DaggerData(samples, tuple(run for part in parts for run in part.runs))


PAPER_WORLD_RUNS = 3
"""DAgger runs the flagship of the paper's world joins: one run's committee succeeds in 97.8-99.2%
without noise on 1000 scenarios, three runs' joined in 99.1-99.7% (docs/flagship.md)."""
CLUTTER_RUNS = 2
"""DAgger runs the clutter flagship joins: one run's committee succeeds in 97.1-97.3% of clutter's
scenarios, two runs' joined in about 98% (docs/worlds.md); more rule bases of one run help less."""


def default_runs(task: Task) -> int:
    """How many independent DAgger runs ``nfarm train-flagship`` joins by default in ``task`` (the moving world's
    flagship is one run's)."""
    if task.several:
        return CLUTTER_RUNS
    return 1 if task.moving else PAPER_WORLD_RUNS


def train_flagship(
    settings: DaggerSettings = DaggerSettings(),
    *,
    task: Task = KELLY1996,
    progress: bool = False,
    keep_data: bool = False,
    runs: int = 1,
) -> tuple[NeuroFuzzyController, DaggerReport]:
    """The flagship of ``runs`` independent DAgger runs (:func:`train_run`, seeded ``settings.seed``,
    ``seed + 1``, ...): one run's model, or every run's rule bases joined in one committee.

    Each run visits and labels its own states, so their rule bases err in different places, which
    the committee's average smooths; the card lists every run's rounds (``run``: 1, 2, ...) and its
    ``dagger`` settings say ``runs``. With ``keep_data`` the report holds every run's data, in order.
    """
    if runs == 1:
        return train_run(settings, task=task, progress=progress, keep_data=keep_data)
    if runs < 1 or settings.learn_centres:
        raise ValueError("runs must be at least 1, and joining runs needs a committee's input sets (no learn_centres)")
    start = time.perf_counter()
    trained = [
        train_run(replace(settings, seed=settings.seed + k), task=task, progress=progress, keep_data=keep_data)
        for k in range(runs)
    ]
    models, reports = zip(*trained, strict=True)
    joined = committee([model.network.member(i) for model in models for i in range(model.spec.members)])
    rounds = [{**r, "run": k + 1} for k, report in enumerate(reports) for r in report.rounds]
    labels = sum(report.expert_labels for report in reports)
    first = models[0].card
    card = {
        **first,
        "dagger": {**first["dagger"], "seed": settings.seed, "runs": runs},
        "expert_labels": labels,
        "rounds": rounds,
        "samples": sum(model.card.get("samples", 0) for model in models),
    }
    data = DaggerData.join([report.data for report in reports]) if keep_data else None
    report = DaggerReport(rounds, labels, time.perf_counter() - start, data)
    return models[0].with_(network=joined, card=card), report


def train_run(
    settings: DaggerSettings = DaggerSettings(),
    *,
    task: Task = KELLY1996,
    progress: bool = False,
    keep_data: bool = False,
) -> tuple[NeuroFuzzyController, DaggerReport]:
    """Demonstrations, then DAgger rounds; returns the deployed controller and a report.

    ``keep_data``: the report also holds the aggregated data set and the runs it came from
    (:class:`DaggerData`, which ``nfarm train-flagship --save-data`` writes); the model is the same either way.

    ``task``: the world it is trained for (:data:`nfarm.world.task.TASKS`). In a variant the expert plans
    in the true world of every state (all obstacles, as they stand at that step), while the data
    keeps what the controller sees there (the nearest obstacle): its own runs (``expert_scenarios``,
    the demonstrations) are read off its paths in those worlds, and DAgger's labels are planned in
    them (:func:`states_to_label`). The model records its task (``model.task``, the file's ``task``).
    """
    if task.variant and settings.sensor_filter and settings.learner_noise is not None:
        raise ValueError(f"the sensor filter averages one still obstacle: sensor_filter=False in {task.name}")
    if settings.learn_centres and settings.spec.members > 1:  # checked here: a study may set the spec later
        raise ValueError("learned input centres need a single rule base (a spec with members=1)")
    run = _DaggerRun(settings, task, progress, keep_data)
    run.first_model(run.first_data())
    run.rounds_overlapped()
    run.finish()
    return run.result()


class _Round(NamedTuple):
    """One DAgger round's learner runs, and the expert's labels at the states of ``pick`` of them."""

    number: int
    """1, 2, ...: its scenarios, its learner's noise and its retraining are seeded by it."""
    candidates: Scenarios
    tried: Trajectories
    """The learner's runs in ``candidates``."""
    pick: np.ndarray
    """The runs whose states are labelled (:func:`failures_first`)."""
    answers: AsyncResult | None = None
    """The labels being made (``.get()``: :func:`_label_chunk`'s answers, chunk by chunk)."""


class _DaggerRun:
    """One DAgger run (:func:`train_run`) and all its state, in steps called in data-flow order:
    :meth:`first_data`, :meth:`first_model`, then each round :meth:`collect` the learner's runs,
    :meth:`label` them (in a worker pool), :meth:`extend` the data with the labels and :meth:`update`
    the model on it (:meth:`rounds_overlapped`); at last :meth:`finish` (polish and committee) and
    :meth:`result` (the card and the report)."""

    def __init__(self, settings: DaggerSettings, task: Task, progress: bool, keep_data: bool) -> None:
        self.settings, self.task, self.progress, self.keep_data = settings, task, progress, keep_data
        self.start = time.perf_counter()
        self.seeds = np.random.SeedSequence(settings.seed).spawn(settings.iterations + 3)
        """Round k's scenarios draw from ``seeds[k]``; 0: the demonstrations, -1: the expert's runs, -2: ``draw``."""
        self.draw = np.random.default_rng(self.seeds[-2])
        """Each round's draw of the older samples (:func:`_draw`)."""
        self.expert = Expert(task, margin=settings.margin)
        self.single = replace(settings.spec, members=1)  # DAgger trains one rule base; the committee comes last
        self.noise = None if settings.learner_noise is None else Noise(*settings.learner_noise)
        self.recording: Recording  # the paper's demonstrations (first_data)
        self.model: NeuroFuzzyController  # the learner, then the deployed controller (first_model on)
        self.obs: list[np.ndarray] = []  # the aggregated data, part by part: the first data set, then round by round
        self.actions: list[np.ndarray] = []
        self.data: Demonstrations  # all of it joined (first_model on)
        self.labels = 0  # the expert's labels in the data (its own runs' and DAgger's)
        self.rounds: list[dict[str, Any]] = []
        self.kept: list[LabelledRun] = []  # with keep_data: the runs the samples come from, in the samples' order

    def first_data(self) -> Demonstrations:
        """The first data set: the paper's demonstrations, and the expert's own runs from random starts
        (``expert_scenarios``), which widen it."""
        s, task = self.settings, self.task
        rng = np.random.default_rng(self.seeds[0])
        self.recording = record_demos(
            s.initial_samples, rng=rng, expert=self.expert, task=task, workers=s.workers, progress=self.progress
        )
        demos = self.recording.demos
        if self.keep_data:
            self.kept += _labelled_runs("demonstration", 0, demos, self.recording.scenarios, self.recording.runs)
        if not s.expert_scenarios:
            return demos
        scenarios = sample_scenarios(s.expert_scenarios, rng=np.random.default_rng(self.seeds[-1]), task=task)
        runs = rollout(self.expert, scenarios, task=task, workers=s.workers, progress=self.progress)
        more = samples_from_runs(runs, scenarios, task, horizon=LABEL_HORIZON)  # its moves in the true world
        if self.keep_data:
            self.kept += _labelled_runs("expert", 0, more, scenarios, runs)
        self.labels += len(more.obs)
        return Demonstrations(
            np.concatenate([demos.obs, more.obs]),
            np.concatenate([demos.actions, more.actions]),
            np.zeros(len(demos) + len(more.obs), np.int64),
            demos.settings,
        )

    def first_model(self, first: Demonstrations) -> None:
        """The first learner, trained on the first data set, which starts the aggregated data."""
        s = self.settings
        model, _ = train_preset(
            self.single, first, s.training(s.first_epochs, s.seed), task=self.task, progress=self.progress
        )
        self.model = self._guarded(model)
        self._aggregate(first.obs, first.actions)

    def rounds_overlapped(self) -> None:
        """DAgger's rounds. A round's labels are made in worker processes while the model retrains
        on the round before's, so each round's learner is one round behind the newest labels."""
        if not self.settings.iterations:
            return
        # load the planner's kernels once: every forked labeller inherits them
        self.expert.best_moves(self.data.obs[:1])
        with background_pool(self.settings.workers) as pool:
            pending = None  # the previous round, being labelled
            for number in range(1, self.settings.iterations + 1):
                started = self.label(pool, self.collect(number))
                if pending is not None:  # retrain on the previous round's labels while this round's are made
                    self.update(pending, self.extend(pending))
                pending = started
            self.update(pending, self.extend(pending))

    def collect(self, number: int) -> _Round:
        """Run the learner on the round's fresh scenarios, as the deployed controller sees them, and pick
        the runs to label: its failures first."""
        s, task = self.settings, self.task
        candidates = sample_scenarios(
            s.candidates_per_iteration, rng=np.random.default_rng(self.seeds[number]), task=task
        )
        learner = _OnAllCores(self.model)
        if self.noise is not None and s.sensor_filter:  # the learner filters as the deployed one will
            learner = SensorFilter(learner, task)
        tried = rollout(learner, candidates, task=task, noise=self.noise, noise_seed=number - 1)
        return _Round(number, candidates, tried, failures_first(tried, s.scenarios_per_iteration))

    def label(self, pool: Pool, picked: _Round) -> _Round:
        """Start the expert labelling the states the picked runs visited, in ``pool``'s workers."""
        thetas = [picked.tried.thetas[i] for i in picked.pick]
        chunks = states_to_label(
            thetas, picked.candidates[picked.pick], task=self.task, every=self.settings.label_every
        )
        n = len(chunks)
        return picked._replace(answers=submit(pool, _label_chunk, chunks, [self.task] * n, [self.settings.margin] * n))

    def extend(self, labelled: _Round) -> int:
        """Add a round's labels (at the states the goal can be reached from) to the data; returns how many."""
        answers = labelled.answers.get()
        new_obs, new_actions = _reachable(answers)
        if self.keep_data:
            every = self.settings.label_every
            self.kept += _learner_runs(
                labelled.number, answers, labelled.tried, labelled.pick, labelled.candidates, every
            )
        self._aggregate(new_obs, new_actions)
        self.labels += len(new_obs)
        return len(new_obs)

    def update(self, labelled: _Round, new: int) -> None:
        """Retrain the model (warm-started) on a draw of the data with the ``new`` newest samples in it."""
        s = self.settings
        sample = _draw(self.data, new, s.round_samples, self.draw)
        train = s.training(s.epochs, s.seed + labelled.number)
        model, report = train_preset(self.single, sample, train, task=self.task, init=self.model)
        self.model = self._guarded(model)
        success = float(np.mean(labelled.tried.outcome == SUCCESS))
        self.rounds.append(
            {
                "round": labelled.number,
                "learner_success": success,
                "labels_added": new,
                "samples": len(self.data),
                "final_rms": report.final_rms,
            }
        )
        if self.progress:
            print(
                f"DAgger round {labelled.number}: learner success {100 * success:.1f}% on "
                f"{len(labelled.tried)} scenarios, +{new} expert labels from {len(labelled.pick)} of its runs, "
                f"{len(self.data)} samples",
                flush=True,
            )

    def finish(self) -> None:
        """The polish pass over all the data, and the committee's further members (``spec.members``),
        each trained from scratch on all of it (with ``workers`` > 1, in forked workers beside the polish)."""
        s, extra = self.settings, list(range(1, self.settings.spec.members))
        beside = s.workers > 1 and bool(extra)
        with background_pool(min(s.workers - 1, len(extra))) if beside else nullcontext() as pool:
            if pool is not None:
                n = len(extra)
                members = submit(pool, _member, [self.single] * n, [self.data] * n, [s] * n, extra, [self.task] * n)
            if s.polish_epochs and s.iterations:
                train = s.training(s.polish_epochs, s.seed + s.iterations + 1, lr=s.lr / 3)
                self.model, _ = train_preset(
                    self.single, self.data, train, task=self.task, init=self.model, progress=self.progress
                )
            if extra:
                fresh = (
                    members.get()
                    if pool is not None
                    else [_member(self.single, self.data, s, i, self.task, self.progress) for i in extra]
                )
                self.model = self.model.with_(network=committee([m.network for m in (self.model, *fresh)]))
        self.model = self.model.with_(heuristics=s.heuristics, margin=s.margin, sensor_filter=s.sensor_filter)

    def result(self) -> tuple[NeuroFuzzyController, DaggerReport]:
        """The deployed controller with its card, and the report (with the kept data)."""
        s = self.settings
        seconds = time.perf_counter() - self.start
        card = {
            **self.model.card,
            "preset": s.spec.name,
            "recipe": "dagger",
            "task": self.task.name,
            "dagger": {**asdict(s), "spec": asdict(s.spec), "heuristics": list(s.heuristics)},
            "expert_labels": self.labels,
            "rounds": self.rounds,
            "versions": versions(),
        }
        kept = _dagger_data(self.data, self.kept, card, self.recording.demos.settings) if self.keep_data else None
        return self.model.with_(card=card), DaggerReport(self.rounds, self.labels, seconds, kept)

    def _aggregate(self, obs: np.ndarray, actions: np.ndarray) -> None:
        """Append samples to the aggregated data."""
        self.obs.append(obs)
        self.actions.append(actions)
        n = sum(map(len, self.obs))
        self.data = Demonstrations(np.concatenate(self.obs), np.concatenate(self.actions), np.zeros(n, np.int64))

    def _guarded(self, model: NeuroFuzzyController) -> NeuroFuzzyController:
        """A trained rule base with the recipe's heuristics and margin (the learner DAgger runs)."""
        return model.with_(heuristics=self.settings.heuristics, margin=self.settings.margin)


def _labelled_runs(
    source: str, round_index: int, samples: Demonstrations, scenarios: Scenarios, runs: Trajectories
) -> list[LabelledRun]:
    """The runs ``samples.episode`` names, in order, each with its samples (a prefix of its moves)."""
    out = []
    for k in np.unique(samples.episode):
        rows = np.flatnonzero(samples.episode == k)
        k = int(k)
        thetas = runs.thetas[k]
        out.append(
            LabelledRun(
                source,
                round_index,
                runs.policy,
                scenarios[k],
                thetas,
                int(runs.outcome[k]),
                np.arange(len(rows)),
                samples.actions[rows],
            )
        )
    return out


def _learner_runs(
    round_index: int,
    answers: list[tuple[np.ndarray, ...]],
    tried: Trajectories,
    pick: np.ndarray,
    candidates: Scenarios,
    every: int,
) -> list[LabelledRun]:
    """A round's labelled runs (``pick`` of ``tried``), each with the states :func:`_reachable` keeps and
    their labels, as :func:`states_to_label` listed them (a run's first ``STATES_PER_RUN``, every ``every``-th)."""
    if answers:
        _, moves, cost = (np.concatenate(part) for part in zip(*answers, strict=True))
    else:
        moves, cost = np.zeros((0, 3)), np.zeros(0)
    out, start = [], 0
    for i in pick:
        thetas = tried.thetas[i]
        steps = np.arange(len(thetas) - 1)[:STATES_PER_RUN:every]
        stop = start + len(steps)
        reachable = np.isfinite(cost[start:stop])
        scenario, outcome = candidates[int(i)], int(tried.outcome[i])
        out.append(
            LabelledRun(
                "learner",
                round_index,
                tried.policy,
                scenario,
                thetas,
                outcome,
                steps[reachable],
                moves[start:stop][reachable],
            )
        )
        start = stop
    if start != len(cost):
        raise RuntimeError("the labelled states do not match the runs they came from")
    return out


def _dagger_data(
    data: Demonstrations, runs: list[LabelledRun], card: dict[str, Any], demos_settings: dict[str, Any]
) -> DaggerData:
    """The aggregated data with each sample's run (``episode``) and the settings that made it."""
    episode = np.concatenate([np.full(len(run.steps), i, np.int64) for i, run in enumerate(runs)] or [[]])
    labels = np.concatenate([run.labels for run in runs] or [np.zeros((0, 3))])
    if len(episode) != len(data) or not np.array_equal(labels, data.actions):
        raise RuntimeError("the kept runs do not give the data DAgger trained on")
    recipe = {key: value for key, value in card["dagger"].items() if key != "workers"}
    sources = {name: sum(run.source == name for run in runs) for name in ("demonstration", "expert", "learner")}
    settings = {
        "samples": len(data),
        "protocol": "dagger",
        "actions": "expert labels",
        "expert": demos_settings.get("expert", Expert.name),
        "runs": len(runs),
        "sources": sources,
        "task": card["task"],
        "demonstrations": demos_settings,
        "dagger": recipe,
    }
    settings = json.loads(json.dumps(settings))  # as the files hold it (lists, not tuples)
    return DaggerData(Demonstrations(data.obs, data.actions, episode.astype(np.int64), settings), tuple(runs))


@dataclass(frozen=True)
class _OnAllCores:
    """The learner with its batches spread over the cores, for DAgger's own runs of it (the
    workers this process forks label and train; they do not act)."""

    model: NeuroFuzzyController

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def margin(self) -> float:
        return self.model.margin

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.model.compiled.act(check_obs(obs), all_cores=True)


def _member(
    spec: FuzzySpec, data: Demonstrations, settings: DaggerSettings, index: int, task: Task, progress: bool = False
) -> NeuroFuzzyController:
    """A further committee member: a fresh rule base trained on all the aggregated data."""
    seed = settings.seed + settings.iterations + 1 + index
    later = settings.member_epochs // 4
    model, _ = train_preset(
        spec, data, settings.training(settings.member_epochs - later, seed), task=task, progress=progress
    )
    if later:
        train = settings.training(later, seed, lr=settings.lr / 3)
        model, _ = train_preset(spec, data, train, task=task, init=model, progress=progress)
    return model


def failures_first(runs: Trajectories, n: int) -> np.ndarray:
    """Indices of ``n`` runs, in run order: every failed run first (up to n), then successes."""
    failed = np.flatnonzero(runs.outcome != SUCCESS)[:n]
    succeeded = np.flatnonzero(runs.outcome == SUCCESS)[: n - len(failed)]
    return np.sort(np.concatenate([failed, succeeded]))


def label_visited(
    runs: Trajectories,
    scenarios: Scenarios,
    *,
    task: Task = KELLY1996,
    workers: int = 1,
    margin: float = LAYER_SETTINGS.margin,
) -> tuple[np.ndarray, np.ndarray]:
    """The expert's (smoothed) best move at the states the runs visited before they ended.

    States from which the goal cannot be reached are left out. Returns obs (m, 7)
    and actions (m, 3): what the controller saw at each state, and the expert's move
    planned in the true world of that state (:func:`states_to_label`).
    """
    chunks = states_to_label(runs.thetas, scenarios, task=task)
    if workers > 1 and len(chunks) > 1:
        n = len(chunks)
        answers = list(process_map(_label_chunk, chunks, [task] * n, [margin] * n, workers=workers))
    else:
        answers = [_label_chunk(chunk, task, margin) for chunk in chunks]
    return _reachable(answers)


def visited_states(
    thetas: Sequence[np.ndarray], scenarios: Scenarios, *, task: Task = KELLY1996, every: int = 1
) -> list[np.ndarray]:
    """The observations of the states each run (its path ``thetas[k]`` in ``scenarios[k]``) visited
    before it ended, every ``every``-th of its first ``STATES_PER_RUN``, in chunks of
    ``Expert.chunk_size`` runs: what the controller saw there (in a variant, the obstacle nearest
    the arm and the goal, at that step)."""
    return [chunk.obs for chunk in states_to_label(thetas, scenarios, task=task, every=every)]


class Visited(NamedTuple):
    """Visited states to label: what the controller saw, and the world the label is planned in."""

    obs: np.ndarray
    """The observations (m, 7) at the states."""
    obstacles: np.ndarray | None = None
    """Every obstacle (m, K, 2) of the world each label is planned in; None: the one-obstacle world
    the observation shows (the default task's)."""
    goal: np.ndarray | None = None
    """The goal (m, 2) of that world; None with ``obstacles``."""


def states_to_label(
    thetas: Sequence[np.ndarray],
    scenarios: Scenarios,
    *,
    task: Task = KELLY1996,
    every: int = 1,
    replan_every: int = REPLAN_EVERY,
) -> list[Visited]:
    """:func:`visited_states` with the world the expert labels each state in, in chunks of
    ``Expert.chunk_size`` runs.

    In the default task the observation shows the whole world, so it is labelled as it stands.
    In a variant the label is planned in the true world: every obstacle, and in a moving world
    the world the expert itself plans a move of step t on (``Expert.act_in_world``): the world of
    step t0 + 1, t0 = t - t % ``replan_every`` (the last step it planned afresh), held still over the
    label's ``LABEL_HORIZON`` steps. So a label is the (smoothed) move the expert would make at that
    state; it plans on the world that judges the move (t + 1) at every replan step, and at every
    step with ``replan_every=1``, which plans a world per state, not one per ten (5 to 7 times the
    labelling time, docs/worlds.md). A held plan lags the world by 9 steps at most (0.018 m of motion)."""
    parts = []
    for k, t in enumerate(thetas):
        before = t[:-1][:STATES_PER_RUN:every]
        if not task.variant:
            parts.append(Visited(task.observe(before, scenarios.obstacle[k], scenarios.goal[k])))
            continue
        steps, rows = np.arange(len(t) - 1)[:STATES_PER_RUN:every], np.full(len(before), k)
        planned = steps - steps % replan_every + 1
        parts.append(Visited(scenarios.observe(task, before, steps, rows), *scenarios.world(planned, rows)))
    size = Expert.chunk_size
    chunks = [parts[i : i + size] for i in range(0, len(parts), size)]
    if not task.variant:
        return [Visited(np.concatenate([p.obs for p in chunk])) for chunk in chunks]
    return [Visited(*(np.concatenate(part) for part in zip(*chunk, strict=True))) for chunk in chunks]


def _label_chunk(chunk: Visited, task: Task, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    expert = Expert(task, cache_size=1, margin=margin)  # world by world
    if chunk.obstacles is None:
        moves, cost = expert.smoothed_moves(chunk.obs, LABEL_HORIZON)
    else:
        moves, cost = expert.smoothed_moves_in(chunk.obs[:, :3], chunk.obstacles, chunk.goal, LABEL_HORIZON)
    return chunk.obs, moves, cost


def _reachable(answers: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Labelled chunks joined, without the states from which the goal cannot be reached."""
    if not answers:
        return np.zeros((0, 7)), np.zeros((0, 3))
    obs, moves, cost = (np.concatenate(part) for part in zip(*answers, strict=True))
    reachable = np.isfinite(cost)
    return obs[reachable], moves[reachable]


def _draw(data: Demonstrations, newest: int, size: int, rng: np.random.Generator) -> Demonstrations:
    """The last ``newest`` samples and a random draw of the others, ``size`` in all (0: all)."""
    if not size or len(data) <= size:
        return data
    older = len(data) - newest
    drawn = np.sort(rng.choice(older, max(size - newest, 0), replace=False))
    keep = np.concatenate([drawn, np.arange(older, len(data))])
    return Demonstrations(data.obs[keep], data.actions[keep], data.episode[keep])
