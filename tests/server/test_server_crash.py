"""Crash test: SIGKILL the server mid-session, then restart it.

The loop process notices its server is gone (heartbeat, parent pid), zeroes torque and goes silent
so the exo's MCU hits its command timeout; its exit record says so. After a restart the session is
``interrupted`` and the recording lost at most 1 s relative to what a viewer had already seen.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import func, select
from websockets.sync.client import connect

from server.db.engine import Database
from server.db.models import SignalChunk
from server.migrate import upgrade
from server.settings import Settings
from tests.helpers.net import free_port
from tests.helpers.server import PASSWORD

REPO = Path(__file__).resolve().parents[2]
MAX_LOSS_S = 1.0


def _serve(data_dir: Path, port: int) -> subprocess.Popen[bytes]:
    env = {**os.environ, "EXOSTRIDE_DATA_DIR": str(data_dir)}
    env.pop("EXOSTRIDE_DB_URL", None)
    return subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--port", str(port)],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _children(pid: int) -> list[int]:
    """Child process ids of ``pid`` (the loop processes of a server)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _reap(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _wait_healthy(base: str, process: subprocess.Popen[bytes], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert process.poll() is None, "server exited"
        try:
            if httpx.get(f"{base}/api/health", timeout=0.5).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise AssertionError("server did not come up")


@pytest.fixture
def data_dir(tmp_path: Path) -> Iterator[Path]:
    from server.auth import Role, create_user

    settings = Settings(data_dir=tmp_path / "data")
    settings.ensure_data_dir()
    upgrade(settings.db_url)
    database = Database(settings.db_url)
    with database.session() as db:
        create_user(db, "op1", Role.operator, PASSWORD)
    database.dispose()
    yield settings.data_dir


@pytest.mark.slow
def test_sigkill_mid_session(data_dir: Path) -> None:
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = _serve(data_dir, port)
    loops: list[int] = []
    try:
        _wait_healthy(base, server)
        token = httpx.post(f"{base}/api/auth/login", json={"username": "op1", "password": PASSWORD}).json()[
            "access_token"
        ]
        auth = {"Authorization": f"Bearer {token}"}
        p = httpx.post(f"{base}/api/participants", json={"code": "PS-CRASH", "body_mass_kg": 65.0}, headers=auth).json()
        sid = httpx.post(f"{base}/api/sessions", json={"participant_id": p["id"]}, headers=auth).json()["id"]
        with connect(f"ws://127.0.0.1:{port}/api/sessions/{sid}/live", additional_headers=auth) as ws:
            assert httpx.post(f"{base}/api/sessions/{sid}/start", headers=auth, timeout=60).status_code == 200
            assert httpx.post(f"{base}/api/sessions/{sid}/rearm", headers=auth).json()["state"] == "armed"
            last_seen_s, beat_at = 0.0, 0.0
            while last_seen_s < 4.0:
                if time.monotonic() - beat_at > 0.5:  # the controller's dashboard: armed stays armed
                    ws.send(json.dumps({"type": "heartbeat"}))
                    beat_at = time.monotonic()
                frame = json.loads(ws.recv(timeout=5))
                if frame["type"] == "telemetry":
                    last_seen_s = frame["time_s"][-1]
            loops = _children(server.pid)
            os.kill(server.pid, signal.SIGKILL)
            killed_at = time.monotonic()
        server.wait(5)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait(5)

    # The orphaned loop zeroes torque and stops commanding; the MCU times out (exit record).
    record_path = data_dir / "loop-exits" / f"loop-exit-{sid}.json"
    while not record_path.is_file() and time.monotonic() - killed_at < 10.0:
        time.sleep(0.05)
    orphans = [pid for pid in loops if Path(f"/proc/{pid}").exists()]
    _reap(orphans)  # only a loop that failed to exit on its own is left; never leave it running
    assert record_path.is_file(), f"the orphaned loop wrote no exit record (still running: {orphans})"
    record = json.loads(record_path.read_text())
    detected_s = time.monotonic() - killed_at
    assert record["state"] == "faulted" and any(f["code"] == "server_lost" for f in record["faults"])
    assert record["mcu"]["torque_nm"] == pytest.approx(0.0, abs=0.5)
    # The MCU latched a fault of its own (the e-stop frame, or its command timeout once commands stopped).
    assert record["mcu"]["state"] in ("estopped", "faulted")
    assert {"fault_estop", "fault_cmd_timeout"} & set(record["mcu"]["faults"])
    assert record["zero_torque_frame_after_s"] is not None and record["zero_torque_frame_after_s"] < 0.05

    # What survived the crash: committed chunks only.
    database = Database(Settings(data_dir=data_dir).db_url)
    with database.session() as db:
        last_t_end_s = db.scalar(select(func.max(SignalChunk.t_end_s)).where(SignalChunk.session_id == sid))
    assert last_t_end_s is not None, "no chunk was committed before the crash"
    last_recorded_s = float(last_t_end_s)
    database.dispose()
    lost_s = last_seen_s - last_recorded_s
    print(f"crash: exit record {record}")
    print(
        f"crash: viewer saw t={last_seen_s:.2f} s, recorded up to {last_recorded_s:.2f} s, lost {lost_s:.2f} s; "
        f"exit record after {detected_s:.2f} s, zero-torque frame {record['zero_torque_frame_after_s'] * 1e3:.1f} ms after the fault"
    )
    assert lost_s <= MAX_LOSS_S

    server = _serve(data_dir, port)
    try:
        _wait_healthy(base, server)
        token = httpx.post(f"{base}/api/auth/login", json={"username": "op1", "password": PASSWORD}).json()[
            "access_token"
        ]
        auth = {"Authorization": f"Bearer {token}"}
        session = httpx.get(f"{base}/api/sessions/{sid}", headers=auth).json()
        assert session["status"] == "interrupted" and session["controller"] is None
        events = httpx.get(f"{base}/api/sessions/{sid}/events", headers=auth).json()
        assert any(e["action"] == "interrupted" for e in events)
        export = httpx.get(f"{base}/api/sessions/{sid}/export.csv", headers=auth).text.splitlines()
        assert len(export) - 1 >= int((last_recorded_s - 0.5) * 100)  # the data is kept
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()
