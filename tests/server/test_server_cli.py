"""`exostride user add`, `db upgrade`, the demo's account and settings precedence (flags > env)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from sqlalchemy import select

from hardware.sources.simulated import simulated_profile
from server.auth import verify_password
from server.cli import build_parser, main
from server.commands import DEMO_OPERATOR, DEMO_PARTICIPANT, ensure_demo, prepare, settings_from
from server.db.engine import Database
from server.db.models import Participant, User
from server.settings import Settings


def _users(settings: Settings) -> dict[str, User]:
    database = Database(settings.db_url)
    with database.session() as db:
        users = {u.username: u for u in db.scalars(select(User))}
    database.dispose()
    return users


def test_flags_override_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("EXOSTRIDE_DATA_DIR", str(tmp_path / "env"))
    monkeypatch.setenv("EXOSTRIDE_PORT", "9001")
    args = build_parser().parse_args(["serve", "--data-dir", str(tmp_path / "flag")])
    s = settings_from(args)
    assert s.data_dir == tmp_path / "flag" and s.db_url == f"sqlite:///{tmp_path / 'flag' / 'exostride.db'}"
    assert s.port == 9001
    s = settings_from(build_parser().parse_args(["serve", "--db", "sqlite:///x.db", "--port", "9002"]))
    assert s.data_dir == tmp_path / "env" and s.db_url == "sqlite:///x.db" and s.port == 9002


def test_default_data_dir_is_the_users_data_folder(monkeypatch: pytest.MonkeyPatch) -> None:
    import platformdirs

    monkeypatch.delenv("EXOSTRIDE_DATA_DIR", raising=False)
    assert Settings().data_dir == Path(platformdirs.user_data_dir("exostride"))


def test_user_add_and_db_upgrade(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    d = str(tmp_path / "d")
    assert main(["db", "upgrade", "--data-dir", d]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("a-long-password\n"))
    assert main(["user", "add", "carol", "--role", "viewer", "--password-stdin", "--data-dir", d]) == 0
    user = _users(Settings(data_dir=Path(d)))["carol"]
    assert user.role == "viewer" and verify_password("a-long-password", user.password_hash)
    assert "a-long-password" not in user.password_hash
    monkeypatch.setattr("sys.stdin", io.StringIO("another-password\n"))
    assert main(["user", "add", "carol", "--role", "admin", "--password-stdin", "--data-dir", d]) == 2
    monkeypatch.setattr("sys.stdin", io.StringIO("short\n"))
    assert main(["user", "add", "dave", "--role", "admin", "--password-stdin", "--data-dir", d]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "at least 8 characters" in err
    with pytest.raises(SystemExit):
        main(["user", "add", "erin", "--role", "root", "--data-dir", d])


def test_demo_creates_its_operator_once(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "demo")
    prepare(settings)
    password = ensure_demo(settings)
    assert password and len(password) >= 12
    users = _users(settings)
    assert users[DEMO_OPERATOR].role == "operator" and verify_password(password, users[DEMO_OPERATOR].password_hash)
    assert password not in users[DEMO_OPERATOR].password_hash
    assert ensure_demo(settings) is None  # printed once; never regenerated or stored in plaintext
    database = Database(settings.db_url)
    with database.session() as db:
        assert db.scalar(select(Participant.paretic_side).where(Participant.code == DEMO_PARTICIPANT)) == "left"
        # as tall as the simulated walker it shows, whom the size-scaled model scales its estimate for
        height_m = db.scalar(select(Participant.height_m).where(Participant.code == DEMO_PARTICIPANT))
    database.dispose()
    assert height_m == pytest.approx(simulated_profile({}, "left").height_m, abs=0.005)
