"""Coverage-guided fuzzing of nfarm's file readers with atheris (optional; not part of CI).

    pip install atheris
    python benchmarks/fuzz_readers.py scenarios -atheris_runs=100000
    python benchmarks/fuzz_readers.py model -max_total_time=600

Each input is written to a file and handed to one reader; any exception other than
nfarm's documented InputError is a crash that atheris reports with the input. The
short hypothesis run of the same idea is tests/test_fuzz_readers.py.
"""

from __future__ import annotations

import contextlib
import sys
import tempfile
from pathlib import Path

from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.errors import InputError
from nfarm.learning.demos import Demonstrations
from nfarm.running.rollout import load_trajectories
from nfarm.world.scenarios import load_scenarios

READERS = {
    "scenarios": load_scenarios,
    "trajectories": load_trajectories,
    "model": NeuroFuzzyController.load,
    "dataset": Demonstrations.load,
}


def main() -> None:
    try:
        import atheris
    except ImportError:
        sys.exit("atheris is not installed: pip install atheris")
    if len(sys.argv) < 2 or sys.argv[1] not in READERS:
        sys.exit(f"usage: {sys.argv[0]} {{{','.join(READERS)}}} [atheris options]")
    read = READERS[sys.argv.pop(1)]
    path = Path(tempfile.mkdtemp()) / "input"

    def one_input(data: bytes) -> None:
        path.write_bytes(data)
        with contextlib.suppress(InputError):
            read(path)

    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
