"""nfarm: neuro-fuzzy control of a three-link robotic arm past an obstacle.

Reproduces Kelly, Challoo et al., "Neuro-Fuzzy Control of a Robotic Arm" (1996)
on the task of ``shared/TASK.md``, with a complete planner as the expert.
"""

__version__ = "0.1.0"

from nfarm.errors import InputError, NfarmError  # noqa: E402
from nfarm.task import KELLY1996, OUTCOMES, Task  # noqa: E402


def load_policy(name_or_path: str, task: Task = KELLY1996):
    """A policy by name ("expert", "greedy", "field") or from a saved model file."""
    from nfarm.controllers import load_policy as _load

    return _load(name_or_path, task)


__all__ = ["KELLY1996", "OUTCOMES", "InputError", "NfarmError", "Task", "load_policy", "__version__"]
