"""The studio's web server (FastAPI): the page, and a JSON API over the task, the recorder and the trainer.

The server holds all the rules; the page only draws what it is sent and sends
keys. ``create_app(task=...)`` serves a variant of the task (TASK.md, "Worlds beyond
the paper"): sessions are judged among every obstacle of the world as it stands at
each step, and controllers run in it. Guards: only loopback (or the bound) host
names are served (no DNS rebinding), state-changing requests from another origin
get 403, bodies over ``MAX_BODY`` get 413, and bad input of every kind gets a 4xx
with one line.
"""

from __future__ import annotations

import functools
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import FastAPI, Header, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException

from nfarm.errors import InputError, NfarmError
from nfarm.learning.demos import Demonstrations, paper_scenarios
from nfarm.studio.jobs import Busy, JobBoard, TrainJob, TrainJobSettings
from nfarm.studio.session import (
    NotFound,
    RunEnded,
    SessionStore,
    file_in,
    parse_scenario_text,
    task_json,
)
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996, OUTCOMES, Task

STATIC = Path(__file__).parent / "static"
MAX_BODY = 2 * 1024 * 1024  # [bytes] largest request body accepted
LOOPBACK = ("127.0.0.1", "localhost", "::1")
SESSION_HEADER = "X-Nfarm-Session"
BASELINE_POLICIES = ("expert", "greedy", "field")
MAX_SEED = 2**63 - 1
STEP = KELLY1996.max_step  # [rad]

Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]
Name = Annotated[str, Field(min_length=1, max_length=200)]
SessionId = Annotated[str | None, Header(alias=SESSION_HEADER, max_length=64)]


class Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class NewSession(Body):
    seed: Seed = 1


class NoArguments(Body):
    pass


class Step(Body):
    dtheta: Annotated[list[Annotated[float, Field(ge=-STEP, le=STEP)]], Field(min_length=3, max_length=3)]
    """The move of each joint [rad], at most the task's step bound."""


class RandomScenario(Body):
    seed: Seed


class ScenarioText(Body):
    text: Annotated[str, Field(min_length=1, max_length=MAX_BODY // 2)]
    """A scenario file (TASK.md) or one scenario object {theta0, obstacle, goal}."""
    index: Annotated[int, Field(ge=0, le=1_000_000)] = 0
    label: Annotated[str, Field(max_length=100)] = "typed in"


class PaperScenario(Body):
    seed: Seed = 0
    index: Annotated[int, Field(ge=0, le=1_000_000)] = 0


class Save(Body):
    name: Name
    successful_only: bool = True
    overwrite: bool = False
    format: Literal["npz", "minari"] = "npz"
    """npz: NAME.npz in the data folder; minari: the Minari dataset nfarm/<task>/NAME-v0 under data/minari."""


class PolicyRun(Body):
    policy: Name
    """expert, greedy, field, or the name of a model in the data folder (a rule base: NAME.fll)."""
    top_rules: Annotated[int, Field(ge=1, le=50)] = 5
    """A rule base's run: the strongest fired rules sent per decision."""


class Train(Body):
    sessions: Annotated[list[Name], Field(max_length=200)] = []
    expert_samples: Annotated[int, Field(ge=0, le=20000)] = 0
    preset: Annotated[str, Field(max_length=20)] = "fnn3"
    epochs: Annotated[int, Field(ge=1, le=5000)] = 300
    eval_scenarios: Annotated[int, Field(ge=0, le=500)] = 20
    seed: Seed = 0
    name: Name = "studio-model"


def create_app(data_dir: str | Path, *, host: str = "127.0.0.1", task: Task = KELLY1996) -> FastAPI:
    """The studio app; recorded sessions go to ``data_dir``, trained models to ``data_dir/models``."""
    studio = _Studio(Path(data_dir).resolve(), task)
    app = FastAPI(
        title="nfarm studio",
        version="1",
        description="Teleoperate the arm of Kelly et al. (1996), record demonstrations, train and compare controllers.",
        docs_url=None,  # the interactive docs load scripts from a CDN; /openapi.json describes the API
        redoc_url=None,
    )
    app.add_middleware(Guard, hosts={*LOOPBACK, host})
    _add_error_handlers(app)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    _add_session_routes(app, studio)
    _add_scenario_routes(app, studio)
    _add_dataset_routes(app, studio)
    _add_run_route(app, studio)
    _add_train_routes(app, studio)
    return app


@dataclass
class _Studio:
    """What the routes share: the data folder, the task, the sessions, the training jobs and the baselines."""

    data: Path
    task: Task
    sessions: SessionStore = field(default_factory=SessionStore)
    jobs: JobBoard = field(default_factory=JobBoard)
    expert_lock: threading.Lock = field(default_factory=threading.Lock)
    baselines: dict[str, Any] = field(default_factory=dict)

    @property
    def models(self) -> Path:
        return self.data / "models"

    def policy(self, name: str) -> Any:
        """A baseline (made once), or a model or rule base (NAME.fll) of the data folder."""
        from nfarm.control.controllers import load_policy
        from nfarm.control.neurofuzzy import NeuroFuzzyController

        if name in BASELINE_POLICIES:
            return self.baselines.setdefault(name, load_policy(name, self.task))
        if name.lower().endswith(".fll"):
            from nfarm.rules.fll import load_fll

            path = file_in(self.models, name[:-4], ".fll")
            if not path.is_file():
                raise NotFound(f"no rule base {name!r} in the data folder")
            return load_fll(path, self.task)
        path = file_in(self.models, name)
        if not path.is_file():
            raise NotFound(f"no model {name!r} in the data folder")
        return NeuroFuzzyController.load(path, self.task)

    def saved_sessions(self, names: list[str]) -> list[Demonstrations]:
        """The saved sessions ``names`` of the data folder, each recorded in this task."""
        parts = []
        for name in names:
            path = file_in(self.data, name)
            if not path.is_file():
                raise NotFound(f"no saved session {name!r} in the data folder")
            parts.append(Demonstrations.load(path))
            recorded_in = _recorded_task(parts[-1])
            if recorded_in != self.task.name:
                raise InputError(
                    f"{path.name} was recorded in {recorded_in}, not {self.task.name}: train on it in nfarm studio "
                    f"--task {recorded_in}"
                )
        return parts


def _state(session: Any, **extra: Any) -> dict[str, Any]:
    return {**session.state(), **extra}


def _add_session_routes(app: FastAPI, studio: _Studio) -> None:
    """The page, the task, and a session: issued, read, stepped and reset."""
    sessions, task = studio.sessions, studio.task

    @app.get("/", include_in_schema=False)
    def page() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    @app.get("/api/task")
    def get_task() -> dict[str, Any]:
        """The task's constants (TASK.md): link lengths, limits, radius, tolerance, step bound."""
        return task_json(task)

    @app.post("/api/session")
    def new_session(body: NewSession) -> dict[str, Any]:
        """Issue a session (one per page load) on a random scenario drawn with ``seed``."""
        scenario = sample_scenarios(1, rng=np.random.default_rng(body.seed), task=task)
        return {**_state(sessions.create(scenario, f"random, seed {body.seed}", task)), "task": task_json(task)}

    @app.get("/api/state")
    def get_state(session_id: SessionId = None) -> dict[str, Any]:
        with sessions.lock:
            return _state(sessions.get(session_id))

    @app.post("/api/step")
    def step(body: Step, session_id: SessionId = None) -> dict[str, Any]:
        """Move the joints by ``dtheta`` and judge the new configuration with the task's rules."""
        with sessions.lock:
            session = sessions.get(session_id)
            session.step(np.array(body.dtheta))
            return _state(session)

    @app.post("/api/reset")
    def reset(body: NoArguments, session_id: SessionId = None) -> dict[str, Any]:
        """Start the current scenario again (a run in progress is recorded as a timeout)."""
        with sessions.lock:
            session = sessions.get(session_id)
            session.reset()
            return _state(session)


def _add_scenario_routes(app: FastAPI, studio: _Studio) -> None:
    """A session's scenario: drawn at random, typed in (or read from a file), or the paper's protocol."""
    sessions, task = studio.sessions, studio.task

    @functools.lru_cache(maxsize=8)
    def protocol(seed: int):
        return paper_scenarios(1, rng=np.random.default_rng(seed), task=task)

    def use_scenario(session_id: str | None, scenario: Any, source: str, **extra: Any) -> dict[str, Any]:
        """Put a scenario into the session (its runs start afresh) and return the new state."""
        with sessions.lock:
            session = sessions.get(session_id)
            session.set_scenario(scenario, source)
            return _state(session, **extra)

    @app.post("/api/scenario/random")
    def random_scenario(body: RandomScenario, session_id: SessionId = None) -> dict[str, Any]:
        scenario = sample_scenarios(1, rng=np.random.default_rng(body.seed), task=task)
        return use_scenario(session_id, scenario, f"random, seed {body.seed}")

    @app.post("/api/scenario/json")
    def json_scenario(body: ScenarioText, session_id: SessionId = None) -> dict[str, Any]:
        """A scenario typed in, or read from a scenario file by the page."""
        scenario = parse_scenario_text(body.text, body.index, task)
        return use_scenario(session_id, scenario, f"{body.label}, scenario {body.index}")

    @app.post("/api/scenario/paper")
    def paper_scenario(body: PaperScenario, session_id: SessionId = None) -> dict[str, Any]:
        """The paper's protocol: obstacle and goal cells in a seeded order, from both extremes."""
        if task.variant:
            raise InputError(f"the paper's protocol places one still obstacle: not in {task.name} (draw or type one)")
        scenarios = protocol(body.seed)
        index = body.index % len(scenarios)
        source = f"paper protocol, seed {body.seed}: {index + 1} of {len(scenarios)}"
        paper = {"seed": body.seed, "index": index, "total": len(scenarios)}
        return use_scenario(session_id, scenarios[index], source, paper=paper)


def _add_dataset_routes(app: FastAPI, studio: _Studio) -> None:
    """A session's runs saved as a dataset; the saved datasets and the policies that can be run, listed."""
    data, models, task = studio.data, studio.models, studio.task

    @app.post("/api/save")
    def save(body: Save, session_id: SessionId = None) -> dict[str, Any]:
        """Save the recorded runs as a dataset that ``nfarm train-preset --data`` reads."""
        path = file_in(data, body.name)
        with studio.sessions.lock:
            session = studio.sessions.get(session_id)
            demos = session.demonstrations(body.successful_only)
            recorded = session.recorded()
        if not len(demos):
            what = "successful run" if body.successful_only else "finished run"
            raise NfarmError(f"nothing to save yet: no {what} recorded in this session")
        if body.format == "minari":
            return _save_minari(data / "minari", path.stem, demos, recorded, task)
        if path.exists() and not body.overwrite:
            raise Conflict(f"{path.name} exists already; pick another name or overwrite it")
        demos.save(path)
        return {"file": path.name, "samples": len(demos), "runs": demos.settings["runs"]}

    @app.get("/api/sessions")
    def list_sessions() -> list[dict[str, Any]]:
        """Saved session files in the data folder, newest first."""
        return [_describe_dataset(p, task) for p in _newest_first(data)]

    @app.get("/api/models")
    def list_models() -> dict[str, Any]:
        """The policies that can be run: the baselines and the models in the data folder."""
        return {
            "baselines": list(BASELINE_POLICIES),
            "models": [_describe_model(p, task) for p in _newest_first(models)]
            + [_describe_rule_base(p, task) for p in _newest_first(models, "*.fll")],
        }


def _add_run_route(app: FastAPI, studio: _Studio) -> None:
    """A controller run on a session's scenario, to animate."""
    task = studio.task

    @app.post("/api/run")
    def run_policy(body: PolicyRun, session_id: SessionId = None) -> dict[str, Any]:
        """Run a controller on the session's scenario; every configuration and joint position, to animate."""
        from nfarm.running.rollout import rollout

        with studio.sessions.lock:
            scenario = studio.sessions.get(session_id).scenario
        policy = studio.policy(body.policy)
        start = time.perf_counter()
        if body.policy == "expert":
            with studio.expert_lock:  # the expert's field cache is not shared between threads
                runs = rollout(policy, scenario, task=task)
        else:
            runs = rollout(policy, scenario, task=task)
        reply = _run_reply(policy, runs, scenario, time.perf_counter() - start, task)
        return reply | _fired_rules(policy, runs, scenario, body.top_rules, task)


def _run_reply(policy: Any, runs: Any, scenario: Any, seconds: float, task: Task) -> dict[str, Any]:
    """A run's outcome, its configurations and joint positions, and in a moving world where the obstacle
    and the goal stand at each frame."""
    thetas = runs.thetas[0]
    reply = {
        "policy": policy.name,
        "outcome": OUTCOMES[int(runs.outcome[0])],
        "steps": len(thetas) - 1,
        "seconds": seconds,
        "thetas": thetas.tolist(),
        "arms": task.fkine_all(thetas).tolist(),
    }
    if task.moving:
        obstacles, goals = scenario.world_of(0, np.arange(len(thetas)))
        reply["world"] = {"obstacles": obstacles.tolist(), "goals": goals.tolist()}
    return reply


def _add_train_routes(app: FastAPI, studio: _Studio) -> None:
    """A training job started in the background, and its progress."""

    @app.post("/api/train", status_code=202)
    def train(body: Train) -> dict[str, Any]:
        """Start training a controller from saved sessions (and expert samples) in the background."""
        parts = studio.saved_sessions(body.sessions)
        if not parts and not body.expert_samples:
            raise NfarmError("pick at least one saved session or some expert samples to train on")
        settings = TrainJobSettings(
            preset=body.preset,
            epochs=body.epochs,
            expert_samples=body.expert_samples,
            eval_scenarios=body.eval_scenarios,
            seed=body.seed,
            model_path=file_in(studio.models, body.name),
        )
        job = studio.jobs.start(TrainJob(secrets.token_urlsafe(8), settings, parts, studio.task))
        return job.status()

    @app.get("/api/train/{job_id}")
    def train_status(job_id: str) -> dict[str, Any]:
        return studio.jobs.get(job_id).status()


def _save_minari(root: Path, name: str, demos: Demonstrations, recorded: Any, task: Task) -> dict[str, Any]:
    """The session's runs that gave samples as the Minari dataset nfarm/<task>/<name>-v0 under ``root``."""
    from nfarm.learning.demos import used_runs
    from nfarm.learning.minari_format import default_id, save_minari

    dataset_id = default_id(task, name.replace(".", "-"))  # Minari names hold no dots
    if (root / dataset_id).exists():  # Minari datasets are never overwritten: a new name or version
        raise Conflict(f"the Minari dataset {dataset_id} exists already; pick another name")
    save_minari(root, dataset_id, *used_runs(demos, *recorded), task, demos.settings)
    return {"dataset": dataset_id, "root": "minari", "samples": len(demos), "runs": demos.settings["runs"]}


class Conflict(NfarmError):
    """The request clashes with what exists (a file of that name)."""


def _newest_first(folder: Path, pattern: str = "*.npz") -> list[Path]:
    if not folder.is_dir():
        return []
    return sorted(folder.glob(pattern), key=lambda p: p.stat().st_mtime, reverse=True)


def _describe_rule_base(path: Path, task: Task) -> dict[str, Any]:
    from nfarm.rules.fll import load_fll

    try:
        rules = load_fll(path, task)
    except NfarmError as exc:
        return {"name": path.name, "error": str(exc).removeprefix(f"{path}: ")}
    return {"name": path.name, "kind": "rule base", "rules": len(rules)}


def _fired_rules(policy: Any, runs: Any, scenario: Any, top: int, task: Task) -> dict[str, Any]:
    """A rule base's run: per decision (step 0 .. steps - 1) its strongest fired rules, and their sentences."""
    from nfarm.rules.base import RuleBase

    if not isinstance(policy, RuleBase):
        return {}
    from nfarm.rules.reading import decisions, fired_rules

    fired, texts = fired_rules(policy, decisions(runs, scenario, task), top)  # what it saw at each step
    return {"fired": fired, "rule_texts": texts}


def _recorded_task(demos: Demonstrations) -> str:
    """The task a dataset was recorded in (its settings say; older files: the default task)."""
    name = demos.settings.get("task", KELLY1996.name)
    return name if isinstance(name, str) else repr(name)[:40]


def _describe_dataset(path: Path, task: Task) -> dict[str, Any]:
    try:
        demos = Demonstrations.load(path)
    except NfarmError as exc:
        return {"name": path.stem, "file": path.name, "error": str(exc).removeprefix(f"{path}: ")}
    recorded_in = _recorded_task(demos)
    if recorded_in != task.name:  # listed, not offered for training here
        return {"name": path.stem, "file": path.name, "error": f"recorded in {recorded_in}"}
    return {
        "name": path.stem,
        "file": path.name,
        "samples": len(demos),
        "runs": int(len(np.unique(demos.episode))),
        "protocol": demos.settings.get("protocol", "?"),
    }


def _describe_model(path: Path, task: Task) -> dict[str, Any]:
    from nfarm.control.neurofuzzy import NeuroFuzzyController

    try:
        model = NeuroFuzzyController.load(path, task)
    except NfarmError as exc:
        return {"name": path.stem, "error": str(exc).removeprefix(f"{path}: ")}
    return {"name": path.stem, "preset": model.spec.name, "samples": model.card.get("samples")}


def _add_error_handlers(app: FastAPI) -> None:
    def reply(status: int, message: str) -> JSONResponse:
        return JSONResponse({"error": message}, status_code=status)

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        problems = []
        for error in exc.errors()[:3]:
            where = ".".join(str(p) for p in error.get("loc", ()) if p != "body") or "body"
            problems.append(f"{where}: {error.get('msg', 'invalid')}")
        return reply(422, "; ".join(problems) or "invalid request")

    @app.exception_handler(HTTPException)
    async def http_error(request: Request, exc: HTTPException) -> JSONResponse:
        return JSONResponse({"error": str(exc.detail)}, status_code=exc.status_code, headers=exc.headers)

    statuses = ((RunEnded, 409), (Conflict, 409), (Busy, 409), (NotFound, 404), (NfarmError, 400), (ValueError, 400))

    @app.exception_handler(Exception)
    async def failed(request: Request, exc: Exception) -> JSONResponse:
        for kind, status in statuses:
            if isinstance(exc, kind):
                return reply(status, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        return reply(500, f"internal error ({type(exc).__name__}); the server keeps running")

    for kind, _ in statuses:
        app.add_exception_handler(kind, failed)


class Guard:
    """ASGI middleware: allowed Host names, same-origin state changes, a body size limit, safe headers."""

    def __init__(self, app: Any, hosts: set[str], max_body: int = MAX_BODY):
        self.app = app
        self.hosts = hosts
        self.max_body = max_body

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        host = headers.get("host", "")
        if _hostname(host) not in self.hosts:
            await _refuse(send, 400, f"host {host[:100]!r} is not served (only {', '.join(sorted(self.hosts))})")
            return
        if scope["method"] not in ("GET", "HEAD", "OPTIONS"):
            origin = headers.get("origin")
            if origin is not None and origin != f"{scope.get('scheme', 'http')}://{host}":
                await _refuse(send, 403, f"cross-origin request from {origin[:100]!r} refused")
                return
            length = headers.get("content-length", "0")
            if not length.isdigit() or int(length) > self.max_body:
                await _refuse(send, 413, f"request body over {self.max_body} bytes (or a bad Content-Length)")
                return
            body, more = [], True
            size = 0
            while more:
                message = await receive()
                if message["type"] == "http.disconnect":
                    return
                size += len(message.get("body", b""))
                if size > self.max_body:
                    await _refuse(send, 413, f"request body over {self.max_body} bytes")
                    return
                body.append(message.get("body", b""))
                more = message.get("more_body", False)
            replay = [{"type": "http.request", "body": b"".join(body), "more_body": False}]

            async def receive_again() -> dict:
                return replay.pop() if replay else await receive()

            await self.app(scope, receive_again, _with_safe_headers(send))
            return
        await self.app(scope, receive, _with_safe_headers(send))


SAFE_HEADERS = [
    (b"content-security-policy", b"default-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"),
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
    (b"cache-control", b"no-store"),
]


def _with_safe_headers(send: Any) -> Any:
    async def sending(message: dict) -> None:
        if message["type"] == "http.response.start":
            message = {**message, "headers": [*message.get("headers", []), *SAFE_HEADERS]}
        await send(message)

    return sending


def _hostname(host: str) -> str:
    """The name part of a Host header: 'a:1' -> 'a', '[::1]:1' -> '::1'."""
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


async def _refuse(send: Any, status: int, message: str) -> None:
    import json

    payload = json.dumps({"error": message}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())]
    await send({"type": "http.response.start", "status": status, "headers": [*headers, *SAFE_HEADERS]})
    await send({"type": "http.response.body", "body": payload})
