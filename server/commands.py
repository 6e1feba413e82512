"""Subcommands of the server layer (see server/cli.py): serve, demo, user add, db upgrade, export c3d."""

from __future__ import annotations

import argparse
import getpass
import os
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.settings import Settings

DEMO_OPERATOR = "demo"
DEMO_PARTICIPANT = "DEMO-PS01"


def _data_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-dir", help="data directory (default: the user's data folder; env EXOSTRIDE_DATA_DIR)")
    parser.add_argument(
        "--db", help="SQLAlchemy database URL (default: SQLite in the data directory; env EXOSTRIDE_DB_URL)"
    )


def _server_options(parser: argparse.ArgumentParser) -> None:
    _data_options(parser)
    parser.add_argument("--host", help="address to listen on (env EXOSTRIDE_HOST, default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port to listen on (env EXOSTRIDE_PORT, default 8000)")
    parser.add_argument(
        "--tls",
        action="store_true",
        help="serve HTTPS with a self-signed certificate kept in the data directory (made on first use)",
    )
    parser.add_argument("--certfile", help="PEM certificate to serve instead (implies --tls; needs --keyfile)")
    parser.add_argument("--keyfile", help="PEM private key of --certfile")
    parser.add_argument(
        "--insecure-http",
        action="store_true",
        help="allow plain HTTP on an address other than loopback (passwords and tokens cross the network in clear)",
    )
    parser.add_argument(
        "--lsl",
        action="store_true",
        help="stream the loop's signals on LSL and take a lab's moment stream as ground truth "
        "(docs/lsl.md; the lsl extra; env EXOSTRIDE_LSL)",
    )
    parser.add_argument(
        "--actuator",
        choices=["exostride", "moteus", "ak"],
        help="the actuator the loops drive (docs/actuators.md; env EXOSTRIDE_ACTUATOR, default exostride)",
    )


@dataclass(frozen=True)
class Listener:
    """How `serve` listens: TLS files (None for plain HTTP) and the lines shown at start-up."""

    certfile: str | None = None
    keyfile: str | None = None
    banner: str = ""


def listener_for(args: argparse.Namespace, settings: Settings) -> Listener:
    """TLS as the flags ask, or plain HTTP where that is safe; raises ValueError saying why not."""
    from server import tls

    certfile, keyfile = getattr(args, "certfile", None), getattr(args, "keyfile", None)
    if (certfile is None) != (keyfile is None):
        raise ValueError("--certfile and --keyfile go together")
    if certfile is not None and keyfile is not None:
        cert = tls.load(Path(certfile), Path(keyfile))
    elif getattr(args, "tls", False):
        cert = tls.ensure_self_signed(settings.data_dir, settings.host)
    else:
        if not tls.is_loopback(settings.host) and not getattr(args, "insecure_http", False):
            raise ValueError(
                f"refusing plain HTTP on {settings.host}: other devices would send passwords and tokens in clear. "
                "Use --tls (self-signed, paired by QR code) or --certfile/--keyfile; "
                "--insecure-http only on a network you trust"
            )
        return Listener()
    settings.https = True
    return Listener(
        str(cert.certfile), str(cert.keyfile), tls.pairing_text(tls.pairing_url(settings.host, settings.port), cert)
    )


def settings_from(args: argparse.Namespace) -> Settings:
    """Settings from the environment, overridden by the flags that were given."""
    overrides: dict[str, Any] = {}
    for flag, field in (("data_dir", "data_dir"), ("db", "db_url"), ("host", "host"), ("port", "port")):
        value = getattr(args, flag, None)
        if value is not None:
            overrides[field] = value
    if "data_dir" in overrides and "db_url" not in overrides:
        overrides["db_url"] = ""  # re-derive the SQLite default inside the new data directory
    if getattr(args, "lsl", False):
        from hardware.lsl.settings import LSL_ENV

        os.environ[LSL_ENV] = "1"  # read by each loop process it spawns (hardware/lsl)
    if getattr(args, "actuator", None):
        from hardware.actuators.factory import ACTUATOR_ENV

        os.environ[ACTUATOR_ENV] = args.actuator  # read by each loop process it spawns (hardware/actuators)
    return Settings(**overrides)


def prepare(settings: Settings) -> None:
    """Create the data directory and bring the database schema up to date."""
    from server.migrate import upgrade

    settings.ensure_data_dir()
    upgrade(settings.db_url)


# Dashboard messages are tiny; a bigger WebSocket frame is refused by the protocol layer.
WS_MAX_MESSAGE_BYTES = 64 * 1024


def _serve(settings: Settings, listener: Listener) -> int:
    import uvicorn

    from server.app import create_app
    from server.dashboard_assets import DashboardAssetsMissing

    try:
        app = create_app(settings)
    except DashboardAssetsMissing as exc:
        print(f"exostride: refusing to start: {exc}", file=sys.stderr)
        return 2
    if listener.banner:
        print(listener.banner, end="")
        sys.stdout.flush()
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level="info",
        ws_ping_interval=5.0,
        ws_max_size=WS_MAX_MESSAGE_BYTES,
        # uvicorn would trust X-Forwarded-For from 127.0.0.1 by default; the app decides instead,
        # from EXOSTRIDE_TRUSTED_PROXIES (server.edge.ForwardedFor).
        proxy_headers=False,
        ssl_certfile=listener.certfile,
        ssl_keyfile=listener.keyfile,
    )
    return 0


def _listener_or_exit(args: argparse.Namespace, settings: Settings) -> Listener | None:
    try:
        return listener_for(args, settings)
    except ValueError as exc:
        print(f"exostride {args.command}: {exc}", file=sys.stderr)
        return None


def cmd_serve(args: argparse.Namespace) -> int:
    settings = settings_from(args)
    if (listener := _listener_or_exit(args, settings)) is None:
        return 2
    prepare(settings)
    return _serve(settings, listener)


def ensure_demo(settings: Settings) -> str | None:
    """Create the demo operator and participant if absent; returns a new password, or None if the account existed."""
    from sqlalchemy import select

    from hardware.sources.simulated import simulated_profile
    from server.auth import Role, create_user
    from server.db.engine import Database
    from server.db.models import Participant, User

    database = Database(settings.db_url)
    password = None
    try:
        with database.session() as db:
            if db.scalar(select(User).where(User.username == DEMO_OPERATOR)) is None:
                password = secrets.token_urlsafe(12)
                create_user(db, DEMO_OPERATOR, Role.operator, password)
            if db.scalar(select(Participant).where(Participant.code == DEMO_PARTICIPANT)) is None:
                db.add(
                    Participant(
                        code=DEMO_PARTICIPANT,
                        body_mass_kg=72.0,
                        # the simulated walker's, whom the size-scaled model scales its estimate for
                        height_m=round(simulated_profile({}, "left").height_m, 2),
                        paretic_side="left",
                        gain_fraction=settings.limits.gain_fraction_default,
                        max_torque_nm=30.0,
                        notes="Simulated post-stroke participant (left paretic) of the embedded demo.",
                    )
                )
    finally:
        database.dispose()
    return password


def cmd_demo(args: argparse.Namespace) -> int:
    settings = settings_from(args)
    if (listener := _listener_or_exit(args, settings)) is None:
        return 2
    prepare(settings)
    password = ensure_demo(settings)
    url = f"{'https' if settings.https else 'http'}://{settings.host}:{settings.port}/"
    print(f"ExoStride demo: {url}")
    print(f"  data: {settings.data_dir}  database: {settings.db_url}")
    if password is not None:
        print(f"  operator account: {DEMO_OPERATOR} / {password}   (shown once; only its hash is stored)")
    else:
        print(f"  operator account: {DEMO_OPERATOR} (created earlier; its password was printed then)")
    print(f"  participant {DEMO_PARTICIPANT}: simulated post-stroke walker, simulated exo on a virtual CAN bus")
    sys.stdout.flush()
    return _serve(settings, listener)


def _read_password(args: argparse.Namespace) -> str:
    if args.password_stdin:
        return sys.stdin.readline().rstrip("\r\n")
    first = getpass.getpass(f"password for {args.name}: ")
    if first != getpass.getpass("repeat: "):
        raise ValueError("passwords do not match")
    return first


def cmd_user_add(args: argparse.Namespace) -> int:
    from server.auth import Role, create_user
    from server.db.engine import Database

    settings = settings_from(args)
    prepare(settings)
    try:
        password = _read_password(args)
        database = Database(settings.db_url)
        try:
            with database.session() as db:
                create_user(db, args.name, Role(args.role), password)
        finally:
            database.dispose()
    except ValueError as exc:
        print(f"exostride user add: {exc}", file=sys.stderr)
        return 2
    print(f"created {args.role} {args.name}")
    return 0


def cmd_db_upgrade(args: argparse.Namespace) -> int:
    settings = settings_from(args)
    prepare(settings)
    print(f"database at head: {settings.db_url}")
    return 0


def cmd_export_c3d(args: argparse.Namespace) -> int:
    from server.db.engine import Database
    from server.db.models import Session as SessionRow
    from server.review.c3d_export import session_c3d_bytes
    from server.review.errors import ReviewError

    settings = settings_from(args)
    prepare(settings)
    database = Database(settings.db_url)
    try:
        with database.session() as db:
            session = db.get(SessionRow, args.session)
            if session is None:
                print(f"exostride export c3d: no session {args.session}", file=sys.stderr)
                return 2
            content = session_c3d_bytes(db, session)
    except ReviewError as exc:
        print(f"exostride export c3d: {exc}", file=sys.stderr)
        return 2
    finally:
        database.dispose()
    Path(args.out).write_bytes(content)
    print(f"session {args.session} written to {args.out} ({len(content)} bytes)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add this layer's subcommands to the `exostride` parser."""
    p = sub.add_parser("serve", help="run the server (no demo account; sources as configured)")
    _server_options(p)
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("demo", help="run the embedded demo: simulated participant and exo, demo operator")
    _server_options(p)
    p.set_defaults(func=cmd_demo)

    user = sub.add_parser("user", help="manage accounts")
    user_sub = user.add_subparsers(dest="user_command", metavar="ACTION", required=True)
    p = user_sub.add_parser("add", help="create an account")
    p.add_argument("name")
    p.add_argument("--role", required=True, choices=["admin", "operator", "viewer"])
    p.add_argument("--password-stdin", action="store_true", help="read the password from the first line of stdin")
    _data_options(p)
    p.set_defaults(func=cmd_user_add)

    db = sub.add_parser("db", help="database maintenance")
    db_sub = db.add_subparsers(dest="db_command", metavar="ACTION", required=True)
    p = db_sub.add_parser("upgrade", help="apply the Alembic migrations")
    _data_options(p)
    p.set_defaults(func=cmd_db_upgrade)

    export = sub.add_parser("export", help="export recorded sessions")
    export_sub = export.add_subparsers(dest="export_command", metavar="FORMAT", required=True)
    p = export_sub.add_parser("c3d", help="a session as c3d (docs/data-format.md, Sessions as c3d)")
    p.add_argument("session", type=int, help="session id")
    p.add_argument("--out", required=True, help="the .c3d file to write")
    _data_options(p)
    p.set_defaults(func=cmd_export_c3d)
