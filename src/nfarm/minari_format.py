"""Demonstrations as Minari datasets (the Farama Foundation's format for Gymnasium datasets).

:func:`save_minari` writes recorded runs as a dataset under a datasets root (what
``MINARI_DATASETS_PATH`` points to), one Minari episode per run, as the nfarm environment
(``nfarm.ENV_IDS``) would have produced it: the observations it gives, the move taken, its
reward, and the run's end (``terminations`` on success, collision or joint_limit,
``truncations`` on a timeout). Each episode's ``options`` hold its scenario, so
``env.reset(options=episode_options)`` starts it again. :func:`load_minari` reads one back
as :class:`~nfarm.demos.Demonstrations`, the samples the native dataset file holds.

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
from typing import Any

import numpy as np

from nfarm import ENV_IDS
from nfarm.demos import Demonstrations
from nfarm.errors import InputError, NfarmError
from nfarm.files import read_json, short
from nfarm.rollout import Trajectories
from nfarm.scenarios import Scenarios
from nfarm.task import COLLISION, JOINT_LIMIT, SUCCESS, TIMEOUT, Task, task_named

ENTRY_POINT = "nfarm.env:ArmEnv"  # what nfarm registers for every id of ENV_IDS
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
    minari = require_minari()
    target = check_target(root, dataset_id)
    root = Path(root)
    episodes = [_episode(scenarios[k], runs.thetas[k], int(runs.outcome[k]), task) for k in range(len(runs))]
    if not episodes:
        raise InputError("no runs to write as a Minari dataset")
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".nfarm-minari-", dir=root) as scratch, _ROOT_LOCK:
        previous = os.environ.get("MINARI_DATASETS_PATH")
        os.environ["MINARI_DATASETS_PATH"] = scratch
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", category=UserWarning, module="minari")  # no author, permalink
                dataset = minari.create_dataset_from_buffers(
                    dataset_id,
                    episodes,
                    env=ENV_IDS[task.name],
                    algorithm_name=f"nfarm {runs.policy}",
                    description=f"nfarm demonstrations: {runs.policy} runs in {task.name} (TASK.md)",
                    data_format=DATA_FORMAT,
                )
                dataset.storage.update_metadata({"nfarm": {"settings": settings, "samples": samples}})
        finally:
            if previous is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = previous
        _publish(Path(scratch), root, dataset_id)
    return target


def _episode(scenario: Scenarios, thetas: np.ndarray, outcome: int, task: Task) -> Any:
    """One run as a Minari episode, as the environment gives it (nfarm.env.transition's rewards)."""
    from minari.data_collector import EpisodeBuffer

    from nfarm.env import transition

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
    return EpisodeBuffer(
        observations=observations,
        actions=actions,
        rewards=rewards,
        terminations=terminations,
        truncations=truncations,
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
    """
    minari = require_minari()
    data_path = _data_path(source)
    task = _check_metadata(data_path, source)
    try:
        dataset = minari.MinariDataset(data_path)
        obs, actions, episode = [], [], []
        ids = {int(m["id"]): m for m in dataset.storage.get_episode_metadata(dataset.episode_indices)}
        for data in dataset.iterate_episodes():
            scenario = (ids.get(int(data.id), {}).get("options") or {}).get("scenario") or {}
            o, a = _checked(data.observations, data.actions, data.id)
            obs.append(o[:-1])
            actions.append(a)
            episode.append(np.full(len(a), int(scenario.get("id", data.id)), dtype=np.int64))
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    except Exception as exc:  # minari and its storage raise all kinds on a malformed dataset
        raise InputError(f"{source}: malformed Minari dataset ({type(exc).__name__}: {exc})") from None
    if not obs:
        raise InputError(f"{source}: the Minari dataset holds no episodes")
    nfarm_meta = dataset.storage.metadata.get("nfarm")
    nfarm_meta = nfarm_meta if isinstance(nfarm_meta, dict) else {}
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
    if spec.get("entry_point") != ENTRY_POINT:
        raise InputError(f"{source}: {env_id} with entry point {short(spec.get('entry_point'))}, not {ENTRY_POINT}")
    return task_named(TASK_OF_ENV[env_id])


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
