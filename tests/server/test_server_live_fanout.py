"""The live fan-out: one encoding per batch, bounded drop-oldest queues, slow clients cut off, acks kept."""

from __future__ import annotations

import asyncio
import json

import pytest

from server import live
from server.live import LiveClient, LiveHub, json_floats


class FakeSocket:
    """A socket whose sends can be held back, to play a slow tablet."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s
        self.sent: list[str] = []
        self.closed_with: int | None = None

    async def send_text(self, text: str) -> None:
        if self.delay_s:
            await asyncio.sleep(self.delay_s)
        self.sent.append(text)

    async def close(self, code: int = 1000, reason: str = "") -> None:
        self.closed_with = code


def test_json_floats_maps_nan_to_null() -> None:
    assert json_floats([1.23456, float("nan"), float("inf")], 2) == [1.23, None, None]


def test_one_encoding_shared_by_every_client() -> None:
    hub = LiveHub(1)
    clients = [LiveClient(FakeSocket(), f"u{i}", "viewer") for i in range(3)]  # type: ignore[arg-type]
    for c in clients:
        hub.add(c)
    text = hub.publish_telemetry({"type": "telemetry", "seq": 0})
    assert all(c.telemetry[-1] is text for c in clients)
    presence = json.loads(clients[0].control[-1])
    assert presence == {
        "type": "presence",
        "viewers": [{"username": f"u{i}", "role": "viewer"} for i in range(3)],
        "controller": None,
    }


def test_full_queue_drops_oldest_but_never_acks() -> None:
    client = LiveClient(FakeSocket(), "u", "viewer")  # type: ignore[arg-type]
    for seq in range(live.TELEMETRY_QUEUE_FRAMES + 10):
        client.push_telemetry(json.dumps({"seq": seq}))
        client.push_control(json.dumps({"type": "ack", "n": seq}))
    assert client.dropped == 10
    assert json.loads(client.telemetry[0])["seq"] == 10
    assert len(client.control) == live.TELEMETRY_QUEUE_FRAMES + 10


_counts: dict[str, int] = {}


async def _run_clients(monkeypatch: pytest.MonkeyPatch) -> tuple[FakeSocket, FakeSocket, LiveClient, LiveClient]:
    monkeypatch.setattr(live, "SLOW_CLIENT_S", 0.2)
    hub = LiveHub(1)
    fast_ws, slow_ws = FakeSocket(), FakeSocket(delay_s=0.05)
    fast, slow = LiveClient(fast_ws, "fast", "viewer"), LiveClient(slow_ws, "slow", "viewer")  # type: ignore[arg-type]
    hub.add(fast)
    hub.add(slow)
    tasks = [asyncio.create_task(c.run_sender()) for c in (fast, slow)]
    hub.publish_control({"type": "ack", "command": "EStop"})
    # One frame every 5 ms for 1 s: the slow socket takes one per 50 ms and falls behind for good.
    seq, end = 0, asyncio.get_running_loop().time() + 1.0
    while asyncio.get_running_loop().time() < end:
        hub.publish_telemetry({"type": "telemetry", "seq": seq})
        seq += 1
        await asyncio.sleep(0.005)
    await asyncio.sleep(0.05)
    _counts["published"] = seq
    for c in (fast, slow):
        c.closed = True
        c.wakeup.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    return fast_ws, slow_ws, fast, slow


def test_slow_client_is_disconnected_and_does_not_delay_the_fast_one(monkeypatch: pytest.MonkeyPatch) -> None:
    fast_ws, slow_ws, fast, slow = asyncio.run(_run_clients(monkeypatch))
    fast_seqs = [json.loads(t)["seq"] for t in fast_ws.sent if '"telemetry"' in t]
    assert fast_seqs == list(range(_counts["published"])) and fast.dropped == 0
    assert slow_ws.closed_with == live.CLOSE_TOO_SLOW and slow.dropped > 0
    # The ack went out first on both sockets, before any telemetry.
    for ws in (fast_ws, slow_ws):
        kinds = [json.loads(t)["type"] for t in ws.sent]
        assert kinds.index("ack") < kinds.index("telemetry")
