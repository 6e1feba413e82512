"""Server test helpers: a migrated database, the real app behind httpx with signed-in users, a test model."""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pandas as pd
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, make_url, text
from sqlalchemy.exc import DBAPIError

from server.app import create_app
from server.auth import Role, hash_password, issue_token
from server.calibration import CalibrationService
from server.db.engine import Database, make_engine
from server.db.models import Bout, User
from server.db.models import Session as SessionRow
from server.migrate import upgrade
from server.recording import SIGNAL_COLUMNS, SessionRecorder
from server.settings import Settings
from server.supervisor import Supervisor

PASSWORD = "correct-horse-battery"
USERS: dict[str, Role] = {
    "admin1": Role.admin,
    "op1": Role.operator,
    "op2": Role.operator,
    "viewer1": Role.viewer,
}
PG_URL = os.environ.get("EXOSTRIDE_TEST_PG_URL")
T = TypeVar("T")


@functools.cache
def postgres_url() -> str:
    """This test process's PostgreSQL database: EXOSTRIDE_TEST_PG_URL itself, or under pytest-xdist
    (``make test`` runs two workers) a database of its own beside it, created on first use, since
    every PostgreSQL test empties the schema of the database it runs on."""
    assert PG_URL, "EXOSTRIDE_TEST_PG_URL is not set"
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker:
        return PG_URL
    base = make_url(PG_URL)
    name = f"{base.database}_{worker}"
    engine = create_engine(base, isolation_level="AUTOCOMMIT")
    try:
        with engine.connect() as conn:
            if conn.execute(text("SELECT 1 FROM pg_database WHERE datname = :n"), {"n": name}).first() is None:
                try:
                    conn.execute(text(f'CREATE DATABASE "{name}"'))
                except DBAPIError as exc:
                    raise RuntimeError(
                        f"pytest-xdist worker {worker} needs a database of its own, {name}: grant the role of "
                        "EXOSTRIDE_TEST_PG_URL CREATEDB (as .ci/run does), or run pytest without -n"
                    ) from exc
    finally:
        engine.dispose()
    return base.set(database=name).render_as_string(hide_password=False)


def reset_postgres() -> str:
    """An empty public schema on this process's database (``postgres_url``), so every PostgreSQL
    test starts from nothing; returns its URL."""
    url = postgres_url()
    engine = make_engine(url)
    with engine.begin() as conn:
        conn.execute(text("DROP SCHEMA public CASCADE"))
        conn.execute(text("CREATE SCHEMA public"))
    engine.dispose()
    return url


def backend_params() -> list[object]:
    """The database backends to run on: SQLite always, PostgreSQL when EXOSTRIDE_TEST_PG_URL is set."""
    postgresql = pytest.param(
        "postgresql", marks=pytest.mark.skipif(not PG_URL, reason="EXOSTRIDE_TEST_PG_URL not set")
    )
    return ["sqlite", postgresql]


def make_settings(tmp_path: Path, backend: str = "sqlite", **overrides: Any) -> Settings:
    """Settings on a fresh data dir under ``tmp_path`` with the database migrated to head; ``overrides``
    are Settings fields (typed and validated by Settings itself, which the tests also feed bad values)."""
    db_url = reset_postgres() if backend == "postgresql" else ""
    settings = Settings(data_dir=tmp_path / "data", db_url=db_url or "", **overrides)
    settings.ensure_data_dir()
    if backend == "sqlite" and settings.db_url == f"sqlite:///{settings.data_dir / SQLITE_NAME}":
        shutil.copyfile(_migrated_sqlite(), settings.data_dir / SQLITE_NAME)
    else:
        upgrade(settings.db_url)
    return settings


SQLITE_NAME = "exostride.db"  # where Settings puts the SQLite database in its data dir


@functools.cache
def _migrated_sqlite() -> Path:
    """One SQLite file migrated to head by Alembic, once per test process; every test database is a
    copy of it (a file copy takes ~1 ms, the migrations ~0.1-0.5 s each on a loaded 2-core machine).
    tests/test_migrations.py runs the migrations themselves on fresh databases."""
    folder = Path(tempfile.mkdtemp(prefix="exostride-migrated-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    path = folder / SQLITE_NAME
    upgrade(f"sqlite:///{path}")  # the engine is disposed after it: the WAL is checkpointed into the file
    assert not path.with_name(SQLITE_NAME + "-wal").exists(), "the migrated template left a WAL file"
    return path


@dataclass
class Api:
    """The app under test plus a bearer header per test user."""

    client: TestClient
    settings: Settings
    tokens: dict[str, str]

    @property
    def app(self) -> FastAPI:
        """The app behind the client (TestClient types it as any ASGI callable)."""
        assert isinstance(self.client.app, FastAPI)
        return self.client.app

    @property
    def db(self) -> Database:
        return self._state("db", Database)

    @property
    def supervisor(self) -> Supervisor:
        return self._state("supervisor", Supervisor)

    @property
    def calibration(self) -> CalibrationService:
        return self._state("calibration", CalibrationService)

    def _state(self, name: str, kind: type[T]) -> T:
        """``app.state.<name>``, checked to be a ``kind`` (Starlette's app state is untyped)."""
        value = getattr(self.app.state, name)
        assert isinstance(value, kind), f"app.state.{name} is a {type(value).__name__}"
        return value

    def auth(self, username: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[username]}"}

    def participant(self, code: str = "PS-001", **fields: object) -> dict[str, Any]:
        """Create a participant as op1; returns its JSON body."""
        body = {"code": code, "body_mass_kg": 70.0, "height_m": 1.7, "paretic_side": "left", **fields}
        r = self.client.post("/api/participants", json=body, headers=self.auth("op1"))
        assert r.status_code == 201, r.text
        return r.json()


@functools.cache
def password_hash() -> str:
    """One scrypt hash of PASSWORD for every test user (hashing is deliberately slow)."""
    return hash_password(PASSWORD)


def open_api(settings: Settings) -> Iterator[Api]:
    """The app on ``settings`` with the USERS signed in (tokens issued directly; login has its own tests)."""
    database = Database(settings.db_url)
    tokens = {}
    with database.session() as db:
        for name, role in USERS.items():
            user = User(username=name, role=role.value, password_hash=password_hash())
            db.add(user)
            db.flush()
            tokens[name], _ = issue_token(db, user, settings.token_lifetime_s)
    database.dispose()
    with TestClient(create_app(settings)) as client:
        yield Api(client, settings, tokens)


def register_test_model(settings: Settings, model_id: str = "test-model") -> str:
    """A small untrained TCN artifact registered in data_dir/models (for listing and creating sessions)."""
    import numpy as np
    import torch

    from estimator.runtime import channels
    from estimator.runtime.artifact import ModelArtifact
    from estimator.runtime.standardizer import Standardizer
    from estimator.training.tcn import TCNConfig, build_model, state_to_numpy

    torch.manual_seed(0)
    config = TCNConfig(n_channels=8)
    ModelArtifact(
        kind=config.kind,
        hyperparameters=config.to_dict(),
        channels=channels.MODEL_CHANNELS,
        standardizer=Standardizer(mean=np.zeros(16), std=np.ones(16)),
        weights=state_to_numpy(build_model(config)),
        fingerprint="0" * 64,
        model_id=model_id,
    ).save(settings.models_dir / f"{model_id}.npz")
    return model_id


def wait_until(check: Callable[[], bool], timeout_s: float = 20.0) -> None:
    """Poll ``check`` until it holds; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def record_stopped_session(
    database: Database,
    participant_id: int,
    walk: pd.DataFrame,
    loop: dict[str, np.ndarray],
    *,
    source: str = "simulated",
    speed_mps: float = 1.0,
    **session_fields: object,
) -> int:
    """A stopped session recorded straight into the database (no loop process): each recorded column
    is the walk's where it has one, else ``loop``'s, else unknown (NaN). Returns the session id."""
    with database.session() as db:
        s = SessionRow(
            participant_id=participant_id,
            model_id="test-model",
            model_path="/m.npz",
            source=source,
            source_options={"speed_mps": speed_mps},
            gain_fraction=0.2,
            max_torque_nm=20,
            body_mass_kg=70,
            status="stopped",
            **session_fields,
        )
        db.add(s)
        db.flush()
        bout = Bout(session_id=s.id)
        db.add(bout)
        db.flush()
        sid, bout_id = s.id, bout.id
    n = len(walk)
    block = np.column_stack(
        [walk[c].to_numpy() if c in walk.columns else loop.get(c, np.full(n, np.nan)) for c in SIGNAL_COLUMNS]
    )
    recorder = SessionRecorder(database, sid, bout_id)
    for first in range(0, n, 50):
        recorder.write(block[first : first + 50].astype(np.float32), first // 50, [], [])
    return sid
