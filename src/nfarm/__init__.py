"""nfarm: neuro-fuzzy control of a three-link robotic arm past an obstacle.

Reproduces Kelly, Challoo et al., "Neuro-Fuzzy Control of a Robotic Arm" (1996)
on the task of ``shared/TASK.md``, with a complete planner as the expert.
"""

__version__ = "0.1.0"
ENV_ID = "nfarm/Kelly1996-v0"  # the Gymnasium environment (nfarm.env), registered below when Gymnasium is installed

from nfarm.errors import InputError, NfarmError  # noqa: E402
from nfarm.task import KELLY1996, OUTCOMES, Task  # noqa: E402


def load_policy(name_or_path: str, task: Task = KELLY1996):
    """A policy by name ("expert", "greedy", "field") or from a saved model file."""
    from nfarm.controllers import load_policy as _load

    return _load(name_or_path, task)


def _register_env() -> None:
    """Register the environment by name only; nfarm.env is imported when one is made."""
    import importlib.util

    if importlib.util.find_spec("gymnasium") is None:
        return
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(ENV_ID, entry_point="nfarm.env:ArmEnv", vector_entry_point="nfarm.env:ArmVectorEnv")


_register_env()

__all__ = ["ENV_ID", "KELLY1996", "OUTCOMES", "InputError", "NfarmError", "Task", "load_policy", "__version__"]
