"""Demonstrations as Minari datasets (the Farama Foundation's format for Gymnasium datasets).

:func:`save_minari` writes recorded runs as a dataset under a datasets root (what
``MINARI_DATASETS_PATH`` points to), one Minari episode per run, as the nfarm environment
(``nfarm.ENV_IDS``) would have produced it: the observations it gives, the move taken, its
reward, and the run's end (``terminations`` on success, collision or joint_limit,
``truncations`` on a timeout). Each episode's ``options`` hold its scenario, so
``env.reset(options=episode_options)`` starts it again. :func:`save_dagger_minari` writes the
data set ``nfarm train-flagship`` trained on (DAgger's): one episode per run it took samples from, whose
actions are the labels it trained on, ``infos["trained"]`` marking the steps that are samples.
:func:`load_minari` reads either back as :class:`~nfarm.learning.demos.Demonstrations`, the samples the
native dataset file holds.

Needs ``pip install 'nfarm[minari]'``; minari is imported only here, when called.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from nfarm import ENV_IDS
from nfarm.errors import InputError, NfarmError
from nfarm.learning.demos import Demonstrations
from nfarm.running.rollout import Trajectories
from nfarm.world.files import read_json, short
from nfarm.world.scenarios import Scenarios
from nfarm.world.task import COLLISION, JOINT_LIMIT, SUCCESS, TIMEOUT, Task, task_named

if TYPE_CHECKING:
    from nfarm.learning.dagger import DaggerData

ENTRY_POINT = "nfarm.apps.env:ArmEnv"  # what nfarm registers for every id of ENV_IDS
READ_ENTRY_POINTS = (ENTRY_POINT, "nfarm.env:ArmEnv")  # ... and what datasets written before the layout record
DATA_FORMAT = "arrow"  # Minari's Arrow storage: pyarrow, which nfarm[parquet] uses already
TASK_OF_ENV = {env_id: task for task, env_id in ENV_IDS.items()}
_ROOT_LOCK = threading.Lock()  # minari reads its datasets root from the environment while it writes


def require_minari() -> Any:
    """The minari module, or an NfarmError naming the extra that installs it."""
    try:
        import minari
    except ImportError:
        raise NfarmError("Minari datasets need minari: pip install 'nfarm[minari]'") from None
    return minari


def default_id(task: Task, source: str = "expert") -> str:
    """The dataset id nfarm writes by default: ``nfarm/<task>/<source>-v0``."""
    return f"nfarm/{task.name}/{source}-v0"


def check_id(dataset_id: str) -> str:
    """A Minari dataset id ``(namespace/)name-vN``; anything else (a path, no version) is an InputError."""
    from minari.dataset.minari_dataset import DATASET_ID_RE

    match = DATASET_ID_RE.fullmatch(dataset_id) if isinstance(dataset_id, str) else None
    if match is None or match.group("version") is None:
        raise InputError(f"{short(dataset_id)}: not a Minari dataset id ((namespace/)name-vN, e.g. nfarm/demos-v0)")
    return dataset_id


def datasets_root() -> Path:
    """Where ``minari.load_dataset`` looks: ``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``."""
    return Path(os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")


def check_target(root: str | os.PathLike, dataset_id: str) -> Path:
    """Where :func:`save_minari` would write ``dataset_id`` under ``root``; refused if taken."""
    require_minari()
    check_id(dataset_id)
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise InputError(f"{root}: not a folder (the Minari datasets root)")
    target = root / dataset_id
    if target.exists():
        raise InputError(f"{target}: a Minari dataset {dataset_id} exists there already")
    return target


def save_minari(
    root: str | os.PathLike,
    dataset_id: str,
    scenarios: Scenarios,
    runs: Trajectories,
    task: Task,
    settings: dict[str, Any],
    *,
    samples: int | None = None,
) -> Path:
    """Write the runs (one per scenario, in order) as the Minari dataset ``dataset_id`` under ``root``.

    ``samples``: the dataset's training samples are its first ``samples`` moves (as in the
    native file, which cuts the last run short); the episodes themselves stay whole. The
    dataset appears complete or not at all; one already there is an InputError.
    """
    episodes = [_episode(scenarios[k], runs.thetas[k], int(runs.outcome[k]), task) for k in range(len(runs))]
    return _create(
        root,
        dataset_id,
        episodes,
        task,
        algorithm_name=f"nfarm {runs.policy}",
        description=f"nfarm demonstrations: {runs.policy} runs in {task.name} (TASK.md)",
        nfarm={"settings": settings, "samples": samples},
    )


def save_dagger_minari(root: str | os.PathLike, dataset_id: str, data: DaggerData, task: Task) -> Path:
    """Write the data set DAgger trained on (``train_flagship(keep_data=True)``) as ``dataset_id`` under ``root``.

    One episode per run of ``data.runs``, in order: its observations, rewards and end as the environment
    gives them, and as its actions the labels DAgger trained on at the steps ``infos["trained"]`` marks
    (the moves the run made at the others). A demonstration's labels are its moves, so it replays; the
    expert's own runs are labelled with the mean of its next moves, and a learner's run with the expert's
    labels, so those do not: the moves made are the differences of the observations' angles.
    Read back (:func:`load_minari`), the marked steps are ``data.samples``, ``episode`` the episode ids.
    """
    episodes = [_episode(r.scenario, r.thetas, r.outcome, task, trained=(r.steps, r.labels)) for r in data.runs]
    meta = [
        {"nfarm": {"source": r.source, "round": r.round, "policy": r.policy, "outcome": r.outcome_name}}
        for r in data.runs
    ]
    nfarm = {
        "settings": data.samples.settings,
        "samples": len(data.samples),
        "protocol": "dagger",
        "actions": "expert labels",
        "trained": "infos",  # the steps that are samples: each episode's infos["trained"]
        "episode_ids": "minari",  # a sample's episode is its Minari episode's id
    }
    description = (
        f"nfarm DAgger data set in {task.name} (TASK.md): the expert's demonstrations and runs, and the learner's runs"
        " with the expert's labels as actions (infos['trained']: the steps trained on)"
    )
    return _create(
        root,
        dataset_id,
        episodes,
        task,
        algorithm_name="nfarm DAgger",
        description=description,
        nfarm=nfarm,
        episode_metadata=meta,
    )


def _create(
    root: str | os.PathLike,
    dataset_id: str,
    episodes: list[Any],
    task: Task,
    *,
    algorithm_name: str,
    description: str,
    nfarm: dict[str, Any],
    episode_metadata: list[dict[str, Any]] | None = None,
) -> Path:
    """Build the dataset in a scratch root inside ``root``, then move it into place."""
    minari = require_minari()
    target = check_target(root, dataset_id)
    root = Path(root)
    if not episodes:
        raise InputError("no runs to write as a Minari dataset")
    root.mkdir(parents=True, exist_ok=True)
    # an absolute scratch root: minari 0.5.4's dataset size (get_size) joins a relative data path to itself
    with tempfile.TemporaryDirectory(prefix=".nfarm-minari-", dir=root.absolute()) as scratch, _ROOT_LOCK:
        previous = os.environ.get("MINARI_DATASETS_PATH")
        os.environ["MINARI_DATASETS_PATH"] = scratch
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", category=UserWarning, module="minari")  # no author, permalink
                dataset = minari.create_dataset_from_buffers(
                    dataset_id,
                    [],  # the episodes follow, added without a size count after each (below)
                    env=ENV_IDS[task.name],
                    algorithm_name=algorithm_name,
                    description=description,
                    data_format=DATA_FORMAT,
                )
                storage = dataset.storage
                _add_episodes(storage, episodes)
                if episode_metadata is not None:
                    storage.update_episode_metadata(episode_metadata, range(len(episodes)))
                storage.update_metadata({"nfarm": nfarm})
        finally:
            if previous is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = previous
        _publish(Path(scratch), root, dataset_id)
    return target


def _add_episodes(storage: Any, episodes: list[Any]) -> None:
    """``storage.update_episodes(episodes)`` with the dataset's size counted once, at the end.

    minari 0.5.4 counts the size of every file of the dataset after each episode it adds, which
    makes a dataset of n episodes cost n**2 file visits (minutes for DAgger's thousands of runs).
    """
    storage.get_size = lambda: 0.0  # an instance attribute: the method itself is left alone
    try:
        storage.update_episodes(episodes)
    finally:
        del storage.get_size
    storage.update_metadata({"dataset_size": storage.get_size()})


def _episode(
    scenario: Scenarios,
    thetas: np.ndarray,
    outcome: int,
    task: Task,
    trained: tuple[np.ndarray, np.ndarray] | None = None,
) -> Any:
    """One run as a Minari episode, as the environment gives it (nfarm.apps.env.transition's rewards).

    ``trained``: (the steps that are samples, their labels): the actions there are the labels, and
    ``infos["trained"]`` (one flag per observation, the last one's False) marks them.
    """
    from minari.data_collector import EpisodeBuffer

    from nfarm.apps.env import transition

    steps = len(thetas) - 1
    if steps < 1:
        raise InputError(f"scenario {int(scenario.ids[0])}: a run of no moves is no episode")
    t = np.arange(steps + 1)
    one = np.zeros(steps + 1, dtype=np.int64)
    observations = scenario.observe(task, thetas, t, one)
    actions = thetas[1:] - thetas[:-1]
    _, rewards, _, _ = transition(task, thetas[:-1], actions, scenario[one[:-1]], t[:-1])
    end = np.zeros(steps, dtype=bool)
    terminations, truncations = end.copy(), end.copy()
    terminations[-1] = outcome in (SUCCESS, COLLISION, JOINT_LIMIT)
    truncations[-1] = outcome == TIMEOUT
    infos = None
    if trained is not None:
        marked, labels = trained
        actions = actions.copy()
        actions[marked] = labels
        flags = np.zeros(steps + 1, dtype=bool)
        flags[marked] = True
        infos = {"trained": flags.tolist()}  # a list: minari 0.5.4's Arrow storage cannot read back a 1-D array
    return EpisodeBuffer(
        observations=observations,
        actions=actions,
        rewards=rewards,
        terminations=terminations,
        truncations=truncations,
        infos=infos,
        options={"scenario": scenario.to_json(task)["scenarios"][0]},
    )


def _publish(scratch: Path, root: Path, dataset_id: str) -> None:
    """Move the finished dataset from the scratch root into ``root``, with Minari's namespace files."""
    parts = dataset_id.split("/")
    for depth in range(1, len(parts)):  # namespace_metadata.json of each namespace level, if missing
        made = scratch.joinpath(*parts[:depth], "namespace_metadata.json")
        if made.exists() and not root.joinpath(*parts[:depth], made.name).exists():
            root.joinpath(*parts[:depth]).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(made, root.joinpath(*parts[:depth], made.name))
    root.joinpath(dataset_id).parent.mkdir(parents=True, exist_ok=True)
    os.rename(scratch / dataset_id, root / dataset_id)


def load_minari(source: str | os.PathLike) -> Demonstrations:
    """The training samples of a Minari dataset: a dataset folder, or an id under :func:`datasets_root`.

    Only datasets of an nfarm environment (``nfarm.ENV_IDS``) are read, their metadata
    checked as plain JSON before minari opens them (so that minari never makes an environment
    from the file's spec: nothing from the file is imported or run); every defect is an
    InputError naming the source.

    The samples are each episode's moves; in a dataset whose ``nfarm`` metadata says
    ``"trained": "infos"`` (DAgger's, :func:`save_dagger_minari`), only the steps its
    ``infos["trained"]`` marks, and with ``"episode_ids": "minari"`` a sample's ``episode`` is its
    episode's id (else its scenario's id).
    """
    minari = require_minari()
    data_path = _data_path(source)
    task = _check_metadata(data_path, source)
    try:
        dataset = minari.MinariDataset(data_path)
        nfarm_meta = dataset.storage.metadata.get("nfarm")
        nfarm_meta = nfarm_meta if isinstance(nfarm_meta, dict) else {}
        marked, by_episode = nfarm_meta.get("trained") == "infos", nfarm_meta.get("episode_ids") == "minari"
        obs, actions, episode = [], [], []
        ids = {int(m["id"]): m for m in dataset.storage.get_episode_metadata(dataset.episode_indices)}
        for data in dataset.iterate_episodes():
            scenario = (ids.get(int(data.id), {}).get("options") or {}).get("scenario") or {}
            o, a = _checked(data.observations, data.actions, data.id)
            keep = _trained(data.infos, len(a), data.id) if marked else slice(None)
            obs.append(o[:-1][keep])
            actions.append(a[keep])
            number = int(data.id) if by_episode else int(scenario.get("id", data.id))
            episode.append(np.full(len(actions[-1]), number, dtype=np.int64))
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    except Exception as exc:  # minari and its storage raise all kinds on a malformed dataset
        raise InputError(f"{source}: malformed Minari dataset ({type(exc).__name__}: {exc})") from None
    if not obs:
        raise InputError(f"{source}: the Minari dataset holds no episodes")
    if not sum(map(len, obs)):
        raise InputError(f"{source}: the Minari dataset marks no step as a sample")
    samples = nfarm_meta.get("samples")
    cut = samples if isinstance(samples, int) and not isinstance(samples, bool) and samples > 0 else None
    settings = nfarm_meta.get("settings")
    settings = dict(settings) if isinstance(settings, dict) else {"task": task.name}
    settings["minari"] = str(dataset.spec.dataset_id)
    return Demonstrations(
        np.concatenate(obs)[:cut], np.concatenate(actions)[:cut], np.concatenate(episode)[:cut], settings
    )


def _data_path(source: str | os.PathLike) -> Path:
    """The ``data`` folder of a dataset folder, or of the dataset ``source`` names under the datasets root."""
    path = Path(source)
    if not path.is_dir():
        if not path.exists():
            check_id(str(source))
        path = datasets_root() / str(source)
        if not path.is_dir():
            raise InputError(
                f"{source}: no dataset file, Minari dataset folder, or Minari dataset in {datasets_root()}"
            )
    for candidate in (path / "data", path):
        if (candidate / "metadata.json").is_file():
            return candidate
    raise InputError(f"{source}: not a Minari dataset folder (no data/metadata.json)")


def _check_metadata(data_path: Path, source: str | os.PathLike) -> Task:
    """The task of a dataset's nfarm environment, from its metadata read as plain JSON."""
    meta = read_json(data_path / "metadata.json")
    if not isinstance(meta, dict):
        raise InputError(f"{source}: Minari metadata must be a JSON object")
    for key in ("dataset_id", "env_spec", "observation_space", "action_space", "data_format"):
        if not isinstance(meta.get(key), str):
            raise InputError(f"{source}: Minari metadata lacks {key!r}")
    try:
        spec = json.loads(meta["env_spec"])
    except json.JSONDecodeError:
        raise InputError(f"{source}: Minari metadata's env_spec is not JSON") from None
    env_id = spec.get("id") if isinstance(spec, dict) else None
    if env_id not in TASK_OF_ENV:
        raise InputError(
            f"{source}: a dataset of {short(env_id)}, not of an nfarm environment ({', '.join(ENV_IDS.values())})"
        )
    if spec.get("entry_point") not in READ_ENTRY_POINTS:
        raise InputError(f"{source}: {env_id} with entry point {short(spec.get('entry_point'))}, not {ENTRY_POINT}")
    return task_named(TASK_OF_ENV[env_id])


def _trained(infos: Any, steps: int, episode_id: Any) -> np.ndarray:
    """An episode's ``infos["trained"]``: which of its ``steps`` moves are samples (a mask of them)."""
    flags = np.asarray(infos.get("trained") if isinstance(infos, dict) else None)
    if flags.dtype != bool or flags.shape != (steps + 1,):
        raise InputError(f"episode {episode_id}: needs infos['trained'], one flag per observation")
    return flags[:-1]


def _checked(observations: Any, actions: Any, episode_id: Any) -> tuple[np.ndarray, np.ndarray]:
    """An episode's observations (T + 1, 7) and actions (T, 3), finite floats."""
    o, a = np.asarray(observations), np.asarray(actions)
    if o.dtype.kind not in "fiu" or a.dtype.kind not in "fiu":
        raise InputError(f"episode {episode_id}: observations and actions must be numeric")
    if a.ndim != 2 or a.shape[1:] != (3,) or len(a) < 1 or o.shape != (len(a) + 1, 7):
        raise InputError(f"episode {episode_id}: needs observations (T + 1, 7) and actions (T, 3), T >= 1")
    o, a = o.astype(float), a.astype(float)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(a))):
        raise InputError(f"episode {episode_id}: holds NaN or infinity")
    return o, a
