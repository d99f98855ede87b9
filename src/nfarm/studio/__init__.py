"""The teleoperation studio: a local web page where a person drives the arm, records
demonstrations, trains a controller from them and compares it with the expert.

Needs the ``studio`` extra (FastAPI, uvicorn): ``pip install 'nfarm[studio]'``.
"""

from __future__ import annotations

from pathlib import Path

from nfarm.errors import NfarmError
from nfarm.world.task import KELLY1996, Task


def serve(
    data_dir: str | Path = "studio",
    *,
    host: str = "127.0.0.1",
    port: int = 8765,
    open_browser: bool = True,
    quiet: bool = False,
    task: Task = KELLY1996,
) -> None:
    """Serve the studio on ``host:port`` in ``task``'s world until interrupted; prints the URL first."""
    try:
        import uvicorn

        from nfarm.studio.app import create_app
    except ImportError as exc:
        raise NfarmError(
            f"the studio needs the 'studio' extra: pip install 'nfarm[studio]' ({exc.name} missing)"
        ) from None
    import socket

    if not 0 <= port <= 65535:
        raise NfarmError(f"--port must be 0..65535, got {port}")
    data = Path(data_dir)
    data.mkdir(parents=True, exist_ok=True)
    app = create_app(data, host=host, task=task)
    try:  # bind first, so a busy port is one clear line and the URL printed is the one served
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
    except OSError as exc:
        raise NfarmError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
    bound = sock.getsockname()[1]
    url = f"http://{'[' + host + ']' if ':' in host else host}:{bound}/"
    world = "" if task is KELLY1996 else f", task {task.name}"
    print(f"nfarm studio: {url} (data in {data.resolve()}{world}; Ctrl+C stops)", flush=True)
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"nfarm studio: warning: {host} is reachable from other machines and the studio has no login", flush=True)
    if open_browser:
        import threading
        import webbrowser

        threading.Timer(1.0, webbrowser.open, (url,)).start()
    config = uvicorn.Config(app, log_level="warning" if quiet else "info", access_log=not quiet)
    uvicorn.Server(config).run(sockets=[sock])
