"""One peer's run in a process of its own: ``python -m nfarm.peers.worker JOB``.

JOB is a JSON object: ``{"peer", "budget", "settings", "seed", "folder", "quiet"}`` (``settings``:
the budget's entry for the peer, :data:`nfarm.peers.BUDGETS`). The worker reads
``folder/scenarios.json``, runs the peer's adapter, which writes its trajectory files, then
writes ``folder/PEER.meta.json`` last, so that a peer whose meta file exists is complete.
Exit status 0: done; 3: the peer's library is missing (the reason on stderr's last line);
anything else: the peer failed.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import sys
import time
from pathlib import Path

MISSING = 3


def main(argv: list[str]) -> int:
    job = json.loads(argv[0])
    from nfarm.peers import PEERS

    peer = PEERS[job["peer"]]
    if peer.library is not None and importlib.util.find_spec(peer.library) is None:
        print(f"{peer.library} is not installed for {sys.executable} ({peer.install})", file=sys.stderr)
        return MISSING
    from nfarm.peers.common import Context
    from nfarm.world.files import write_json
    from nfarm.world.scenarios import load_scenarios

    folder = Path(job["folder"])
    context = Context(
        peer.name, job["budget"], folder, load_scenarios(folder / "scenarios.json"), int(job["seed"]), job["quiet"]
    )
    settings = job["settings"]
    adapter = importlib.import_module(f"nfarm.peers.{peer.module}")
    start = time.perf_counter()
    meta = adapter.run(peer.name, settings, context)
    meta = {
        "peer": peer.name,
        "budget": job["budget"],
        "seed": int(job["seed"]),
        "settings": settings,
        "seconds": time.perf_counter() - start,
        "python": sys.executable,
        **meta,
    }
    write_json(folder / f"{peer.name}.meta.json", meta, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
