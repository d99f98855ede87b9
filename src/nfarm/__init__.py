"""nfarm: neuro-fuzzy control of a three-link robotic arm past an obstacle.

Reproduces Kelly, Challoo et al., "Neuro-Fuzzy Control of a Robotic Arm" (1996)
on the task of ``shared/TASK.md``, with a complete planner as the expert.
"""

__version__ = "0.1.0"
ENV_ID = "nfarm/Kelly1996-v0"  # the Gymnasium environment (nfarm.apps.env), registered below with Gymnasium installed
ENV_IDS = {  # the environment of each task (TASK.md's variants beside the default)
    "kelly1996": ENV_ID,
    "kelly1996-clutter": "nfarm/Kelly1996Clutter-v0",
    "kelly1996-moving": "nfarm/Kelly1996Moving-v0",
}

from nfarm.errors import InputError, NfarmError  # noqa: E402
from nfarm.world.task import KELLY1996, OUTCOMES, Task  # noqa: E402


def load_policy(name_or_path: str, task: Task = KELLY1996):
    """A policy by name ("expert", "greedy", "field") or from a saved model file."""
    from nfarm.control.controllers import load_policy as _load

    return _load(name_or_path, task)


def _register_env() -> None:
    """Register the environments by name only; nfarm.apps.env is imported when one is made."""
    import importlib.util

    if importlib.util.find_spec("gymnasium") is None:
        return
    from gymnasium.envs.registration import register, registry

    for task, env_id in ENV_IDS.items():
        if env_id not in registry:
            kwargs = {} if env_id == ENV_ID else {"task": task}
            register(
                env_id,
                entry_point="nfarm.apps.env:ArmEnv",
                vector_entry_point="nfarm.apps.env:ArmVectorEnv",
                kwargs=kwargs,
            )


_register_env()

__all__ = [
    "ENV_ID",
    "ENV_IDS",
    "KELLY1996",
    "OUTCOMES",
    "InputError",
    "NfarmError",
    "Task",
    "load_policy",
    "__version__",
]
