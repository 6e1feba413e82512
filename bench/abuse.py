"""`exostride bench abuse`: an armed simulated session while the HTTP edge is attacked.

The real server runs in its own process (:func:`bench.loop.bench_server`) with an armed simulated
session whose dashboard (:func:`bench.loop._watch_session`, one viewer sending heartbeats) stays
connected. An attacker process, all traffic to 127.0.0.1 and bounded in count and time, then runs
at once: ``--login-workers`` concurrent failed logins for ``--login-seconds``; unauthenticated
bodies of ``--body-mb`` megabytes (declared by Content-Length, and chunked); ``--ws-clients``
authenticated WebSocket viewers that never read a frame; and one gzip-bomb ground-truth upload
(``--gzip-mb`` megabytes of CSV once decompressed). Meanwhile this process e-stops and re-arms the
session through the API every ``--estop-every`` seconds (:func:`bench.loop.estop_cycles`) and
samples the server's resident memory. E-stop latency, samples lost and loop faults are measured as
``exostride bench loop --viewers`` does; ``loop_faults`` counts faults other than the e-stops asked
for, plus 1 if the session is no longer running at the end.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import gzip
import io
import json
import math
import multiprocessing as mp
import os
import socket
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from bench.loop import (
    BENCH_PASSWORD,
    _watch_session,
    api_to_fault_delays_s,
    bench_server,
    create_session,
    estop_cycles,
    samples_lost_per_viewer,
)

CHUNK_BYTES = 64 * 1024
BODY_REPEAT_S = 2.0  # each body size is sent again this often while the attack lasts
RSS_SAMPLE_S = 0.1
EARLY_ANSWER_S = 0.05


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="exostride bench abuse", description=__doc__.splitlines()[0])
    p.add_argument(
        "--seconds", type=float, default=25.0, help="length of the attack and of the e-stop measurement (default 25)"
    )
    p.add_argument("--login-seconds", type=float, default=20.0, help="length of the failed-login flood (default 20)")
    p.add_argument("--login-workers", type=int, default=16, help="concurrent failed logins (default 16)")
    p.add_argument(
        "--body-mb", default="10,50", help="sizes of the unauthenticated bodies in MB, comma-separated (default 10,50)"
    )
    p.add_argument("--ws-clients", type=int, default=50, help="WebSocket viewers that never read (default 50)")
    p.add_argument(
        "--gzip-mb", type=float, default=400.0, help="decompressed size of the gzip bomb in MB (0: none; default 400)"
    )
    p.add_argument("--estop-every", type=float, default=2.0, help="seconds between e-stops (default 2)")
    p.add_argument(
        "--attacker-nice",
        type=int,
        default=0,
        help="niceness of the attacker process (default 0); on a small machine the attacker's own CPU "
        "competes with the server and loop, which a remote attacker's would not",
    )
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    args = p.parse_args(list(argv))
    try:
        args.body_mb = [float(x) for x in args.body_mb.split(",") if x.strip()]
    except ValueError:
        p.error(f"--body-mb must be numbers separated by commas, not {args.body_mb!r}")
    if not (math.isfinite(args.seconds) and 2.0 <= args.seconds <= 600.0):
        p.error("--seconds must be between 2 and 600")
    if not (0.0 <= args.login_seconds <= args.seconds):
        p.error("--login-seconds must be between 0 and --seconds")
    if not 0 <= args.login_workers <= 64:
        p.error("--login-workers must be between 0 and 64")
    if not 0 <= args.ws_clients <= 200:
        p.error("--ws-clients must be between 0 and 200")
    if any(not 0.0 < mb <= 100.0 for mb in args.body_mb):
        p.error("--body-mb sizes must be in (0, 100]")
    if not 0.0 <= args.gzip_mb <= 1000.0:
        p.error("--gzip-mb must be between 0 and 1000")
    if args.estop_every < 1.0:
        p.error("--estop-every must be >= 1 s (each e-stop is followed by a re-arm)")
    if not 0 <= args.attacker_nice <= 19:
        p.error("--attacker-nice must be between 0 and 19")
    return args


def gzip_bomb(decompressed_mb: float) -> bytes:
    """A gzip file of CSV rows (``time_s,torque_nm``) that decompresses to ``decompressed_mb`` MB."""
    row = b"0.000,0.000\n"
    block = row * (CHUNK_BYTES // len(row))
    out = io.BytesIO()
    # level 1 (as a fast compressor would): ~1.9 MB for 400 MB, like the bomb of the finding
    with gzip.GzipFile(fileobj=out, mode="wb", compresslevel=1) as gz:
        gz.write(b"time_s,torque_nm\n")
        for _ in range(int(decompressed_mb * 1e6 / len(block))):
            gz.write(block)
    return out.getvalue()


# -- the attacker process ------------------------------------------------------------------------
async def _status_line(reader: asyncio.StreamReader) -> int:
    line = await reader.readline()
    parts = line.split()
    return int(parts[1]) if len(parts) >= 2 and parts[1].isdigit() else 0


async def post_raw(port: int, path: str, size_bytes: int, chunked: bool, headers: str = "") -> int:
    """POST ``size_bytes`` of JSON-ish bytes without credentials, stopping as soon as the server
    answers; returns the status (0 when the connection ended without one)."""
    try:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
    except OSError:
        return 0
    framing = "Transfer-Encoding: chunked" if chunked else f"Content-Length: {size_bytes}"
    writer.write(
        f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
        f"{headers}{framing}\r\nConnection: close\r\n\r\n".encode()
    )
    answer = asyncio.ensure_future(_status_line(reader))
    # An early answer (before the body) is read first: the server closes the connection behind
    # it, and a reset would discard a status line still unread.
    await asyncio.wait({answer}, timeout=EARLY_ANSWER_S)
    piece, sent = b" " * CHUNK_BYTES, 0
    try:
        while sent < size_bytes and not answer.done():
            data = piece[: min(CHUNK_BYTES, size_bytes - sent)]
            writer.write(f"{len(data):x}\r\n".encode() + data + b"\r\n" if chunked else data)
            await writer.drain()
            sent += len(data)
        if chunked and not answer.done():
            writer.write(b"0\r\n\r\n")
            await writer.drain()
    except OSError:
        pass  # the server answered and closed while we were still sending
    try:
        return await asyncio.wait_for(answer, 30.0)
    except (OSError, TimeoutError, ValueError):
        return 0
    finally:
        writer.close()


def _silent_viewer(port: int, sid: int, token: str) -> socket.socket | None:
    """An authenticated WebSocket that reads its handshake and then never another byte."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.settimeout(10.0)
    try:
        sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall(
            f"GET /api/sessions/{sid}/live HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            f"Authorization: Bearer {token}\r\n\r\n".encode()
        )
        head = b""
        while b"\r\n\r\n" not in head and len(head) < 4096:
            head += sock.recv(1)  # one byte at a time: not one byte of telemetry is read
        if not head.startswith(b"HTTP/1.1 101"):
            sock.close()
            return None
        return sock
    except OSError:
        sock.close()
        return None


def closed_by_server(sockets: Sequence[socket.socket], server_port: int) -> int:
    """How many of these loopback client sockets the server has closed, seen from /proc/net/tcp
    without reading what they hold: the server's end left ESTABLISHED (its FIN waits behind the
    unread frames, so the client's end still looks open)."""
    mine = {f"{s.getsockname()[1]:04X}" for s in sockets}
    try:
        with open("/proc/net/tcp") as f:
            rows = [line.split() for line in f.readlines()[1:]]
    except OSError:
        return -1
    established = {
        row[2].split(":")[1]
        for row in rows
        if row[1].split(":")[1] == f"{server_port:04X}" and row[2].split(":")[1] in mine and row[3] == "01"
    }
    return len(mine - established)


def _attack(
    port: int, token: str, sid: int, upload_sid: int, args: dict[str, Any], ready: Any, go: Any, out: Any
) -> None:
    """Attacker process: prepares the gzip bomb, signals ``ready``, attacks from ``go`` on."""
    import resource

    import httpx

    os.nice(args["attacker_nice"])
    bomb = gzip_bomb(args["gzip_mb"]) if args["gzip_mb"] > 0 else b""
    ready.set()
    go.wait()
    result: dict[str, Any] = {
        "login_attempts": 0,
        "login_401s": 0,
        "login_429s": 0,
        "login_other": 0,
        "bodies_sent": 0,
        "body_rejections": 0,
        "body_statuses": [],
        "ws_clients": 0,
        "ws_clients_closed_by_server": 0,
        "gzip_status": None,
        "gzip_upload_s": None,
        "gzip_bomb_mb": round(len(bomb) / 1e6, 2),
    }
    start = time.monotonic()
    end = start + args["seconds"]

    async def login_worker(client: httpx.AsyncClient) -> None:
        while time.monotonic() < start + args["login_seconds"]:
            try:
                r = await client.post(
                    "/api/auth/login", json={"username": "bench", "password": "wrong-" + BENCH_PASSWORD}
                )
                code = r.status_code
            except httpx.HTTPError:
                code = 0
            result["login_attempts"] += 1
            key = {401: "login_401s", 429: "login_429s"}.get(code, "login_other")
            result[key] += 1

    async def bodies() -> None:
        while time.monotonic() < end:
            for mb in args["body_mb"]:
                for chunked in (False, True):
                    status = await post_raw(port, "/api/participants", int(mb * 1e6), chunked)
                    result["bodies_sent"] += 1
                    result["body_statuses"].append(status)
                    result["body_rejections"] += status in (401, 413)
            await asyncio.sleep(BODY_REPEAT_S)

    async def upload(client: httpx.AsyncClient) -> None:
        if not bomb:
            return
        t0 = time.monotonic()
        try:
            r = await client.post(
                f"/api/sessions/{upload_sid}/ground-truth",
                headers={"Authorization": f"Bearer {token}"},
                files={"file": ("trial.csv.gz", bomb, "application/gzip")},
                timeout=120.0,
            )
            result["gzip_status"] = r.status_code
        except httpx.HTTPError as exc:
            result["gzip_status"] = f"error: {type(exc).__name__}"
        result["gzip_upload_s"] = round(time.monotonic() - t0, 3)

    async def main() -> None:
        limits = httpx.Limits(max_connections=args["login_workers"] + 4)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=30.0, limits=limits) as client:
            viewers = await asyncio.gather(
                *(asyncio.to_thread(_silent_viewer, port, sid, token) for _ in range(args["ws_clients"]))
            )
            result["ws_clients"] = sum(v is not None for v in viewers)
            await asyncio.gather(
                *(login_worker(client) for _ in range(args["login_workers"])),
                bodies(),
                upload(client),
            )
            await asyncio.sleep(max(0.0, end - time.monotonic()))
            silent = [v for v in viewers if v is not None]
            result["ws_clients_closed_by_server"] = closed_by_server(silent, port)
            for v in silent:
                v.close()

    cpu_before = resource.getrusage(resource.RUSAGE_SELF)
    asyncio.run(main())
    cpu_after = resource.getrusage(resource.RUSAGE_SELF)
    result["attack_s"] = round(time.monotonic() - start, 3)
    result["attacker_cpu_s"] = round(
        cpu_after.ru_utime + cpu_after.ru_stime - cpu_before.ru_utime - cpu_before.ru_stime, 2
    )
    out.put(result)


def _rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used so far (from /proc)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def measure_abuse(args: argparse.Namespace) -> dict[str, Any]:
    """Run the attack on an armed session and return the measures (see the module docstring)."""
    import numpy as np

    ctx = mp.get_context("spawn")
    done, watched_q = ctx.Event(), ctx.Queue()
    ready, go, attack_q = ctx.Event(), ctx.Event(), ctx.Queue()
    watcher = attacker = None
    rss: list[float] = []
    try:
        with bench_server() as bench:
            http = bench.http
            sid = create_session(bench, "ABUSE-01")
            upload_sid = create_session(bench, "ABUSE-02")
            attack_args = {
                k: getattr(args, k)
                for k in (
                    "seconds",
                    "login_seconds",
                    "login_workers",
                    "body_mb",
                    "ws_clients",
                    "gzip_mb",
                    "attacker_nice",
                )
            }
            attacker = ctx.Process(
                target=_attack,
                args=(bench.port, bench.token, sid, upload_sid, attack_args, ready, go, attack_q),
                daemon=True,
            )
            attacker.start()
            watcher = ctx.Process(
                target=_watch_session, args=(bench.port, sid, bench.token, 1, done, watched_q), daemon=True
            )
            watcher.start()
            http.post(f"/api/sessions/{sid}/control")
            if not ready.wait(120.0):
                raise RuntimeError("the attacker process did not get ready")
            time.sleep(1.0)  # the dashboard is connected
            if (
                not http.post(f"/api/sessions/{sid}/start").json()["ok"]
                or not http.post(f"/api/sessions/{sid}/rearm").json()["ok"]
            ):
                raise RuntimeError("the session did not start and arm")
            sampling = threading.Event()

            def sample() -> None:
                while not sampling.wait(RSS_SAMPLE_S):
                    rss.append(_rss_mb(bench.pid))

            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            cpu_before_s = _cpu_s(bench.pid)
            go.set()
            calls, rearm_failures = estop_cycles(http, sid, args.seconds, args.estop_every)
            attack = attack_q.get(timeout=args.seconds + 180.0)
            server_cpu_s = _cpu_s(bench.pid) - cpu_before_s
            sampling.set()
            time.sleep(0.3)
            final = http.get(f"/api/sessions/{sid}").json()
            events = http.get(f"/api/sessions/{sid}/events").json()
            done.set()
            watched = watched_q.get(timeout=30)
            http.post(f"/api/sessions/{sid}/stop")
    finally:
        done.set()
        go.set()
        for process in (watcher, attacker):
            if process is not None:
                process.join(10)
                if process.is_alive():
                    process.kill()
    health = watched["health"]
    lost = samples_lost_per_viewer(watched)
    api_to_fault_s = np.array(api_to_fault_delays_s(calls, watched))
    tap_ms = float(health.get("estop_latency_ms_p99") or 0.0)
    api_ms_p99 = float(np.percentile(api_to_fault_s, 99) * 1e3) if len(api_to_fault_s) else math.nan
    still_running = final.get("status") == "running"
    body_statuses = attack.pop("body_statuses")
    return {
        "loop_faults": len(watched["other_faults"]) + (0 if still_running else 1),
        "fault_codes": sorted(set(watched["other_faults"])),
        "samples_lost": int(lost[0]) if lost else -1,
        "estop_latency_ms_p99": round(api_ms_p99 + tap_ms, 3),
        "estops": len(calls),
        "estops_measured": len(api_to_fault_s),
        "rearm_failures": rearm_failures,
        **attack,
        "body_statuses": sorted(set(body_statuses)),
        "rss_mb_max": round(max(rss), 1) if rss else math.nan,
        "server_cpu_s": round(server_cpu_s, 2),
        # faults other than the e-stops asked for, as the session's events recorded them
        "fault_events": [
            f"{e['action']}: {e['message']}"
            for e in events
            if e["kind"] in ("fault", "lifecycle") and e["action"] not in ("estop", "rearm", "start")
        ][:8],
        "final_status": final.get("status"),
        "final_state": final.get("state"),
        "seconds": args.seconds,
        "login_seconds": args.login_seconds,
        "login_workers": args.login_workers,
        "attacker_nice": args.attacker_nice,
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse(sys.argv[1:] if argv is None else argv)
    result = measure_abuse(args)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
