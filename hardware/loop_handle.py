"""The server's handle on one loop process: spawn it, send commands, collect Acks and telemetry.

When the loop dies or hangs (no tick for ``LOOP_STALL_S``), :attr:`LoopProcess.alive` turns False and
:meth:`LoopProcess.send` returns a failed Ack, never an exception; the MCU stops receiving commands
and zeroes torque on its own command timeout (50 ms). The loop's side is :mod:`hardware.loop_process`.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import queue
import signal
import threading
import time
from ctypes import c_double
from multiprocessing.connection import Connection
from multiprocessing.queues import Queue

from hardware.channel import Ack, Command, LoopConfig, LoopState, Shutdown, Telemetry
from hardware.loop_process import ExitRecord, child_main
from hardware.rig import validate_config

log = logging.getLogger(__name__)

SPAWN_TIMEOUT_S: float = 60.0
TELEMETRY_QUEUE_BATCHES: int = 256
LOOP_STALL_S: float = 2.0  # a loop thread silent this long counts as dead
ACK_POLL_S: float = 0.02


class LoopProcess:
    """The server's handle on one loop process (see the module docstring for failure behaviour)."""

    def __init__(
        self,
        process: mp.process.BaseProcess,
        conn: Connection,
        telemetry: Queue[Telemetry],
        server_beat: c_double,
        loop_beat: c_double,
        config: LoopConfig,
    ) -> None:
        self._process = process
        self._conn = conn
        self._telemetry = telemetry
        self._server_beat = server_beat
        self._loop_beat = loop_beat
        self.config = config
        self._send_lock = threading.Lock()  # one writer on the pipe at a time
        self._recv_lock = threading.Lock()  # one reader; Acks for others wait in _acks
        self._acks: dict[int, Ack] = {}
        self._next_id = 0
        self.last_state = LoopState.STOPPED
        self.stall_s = LOOP_STALL_S
        self.scheduling = "normal"  # what the loop got: "SCHED_FIFO 50", "nice -10" or "normal"

    @classmethod
    def spawn(cls, config: LoopConfig, timeout_s: float = SPAWN_TIMEOUT_S) -> LoopProcess:
        """Start the loop process and wait until it is ready (raises RuntimeError if it fails)."""
        validate_config(config)
        ctx = mp.get_context("spawn")
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        telemetry: Queue[Telemetry] = ctx.Queue(maxsize=TELEMETRY_QUEUE_BATCHES)
        # CLOCK_MONOTONIC stamps in shared memory, written by one side each, read without a lock
        server_beat = ctx.RawValue(c_double, time.monotonic())
        loop_beat = ctx.RawValue(c_double, 0.0)
        process = ctx.Process(
            target=child_main,
            args=(config, child_conn, telemetry, server_beat, loop_beat),
            name=f"exostride-loop-{config.session_id}",
            daemon=True,
        )
        process.start()
        child_conn.close()
        deadline = time.monotonic() + timeout_s
        while not parent_conn.poll(0.05):
            server_beat.value = time.monotonic()
            if not process.is_alive() or time.monotonic() > deadline:
                process.kill()
                raise RuntimeError(f"loop process for session {config.session_id} failed to start")
        try:
            kind, detail = parent_conn.recv()
        except (EOFError, OSError):  # it died before a word: killed, or crashed outside Python
            process.join(2.0)
            kind, detail = "error", f"exited with code {process.exitcode}"
        loop_beat.value = time.monotonic()
        if kind != "ready":
            process.join(2.0)
            raise RuntimeError(f"loop process for session {config.session_id} failed to start: {detail}")
        handle = cls(process, parent_conn, telemetry, server_beat, loop_beat, config)
        handle.scheduling = str(detail)
        log.info("loop process %s (session %s) runs with scheduling %s", process.pid, config.session_id, detail)
        return handle

    @property
    def pid(self) -> int | None:
        return self._process.pid

    @property
    def alive(self) -> bool:
        """The process runs and its loop thread ticked within ``stall_s`` (a hung loop is dead)."""
        return self._process.is_alive() and self.loop_heartbeat_age_s() < self.stall_s

    def heartbeat(self) -> None:
        """Tell the loop the server is alive; call at ≥ 10 Hz."""
        self._server_beat.value = time.monotonic()

    def send(self, command: Command, timeout_s: float = 1.0) -> Ack:
        """Send one command and wait for its Ack; a dead loop gives a failed Ack, never an exception."""
        cmd_id = self.submit(command)
        return self.wait_ack(cmd_id, type(command).__name__, timeout_s)

    def submit(self, command: Command) -> int:
        """Write one command to the pipe at once and return its id (0: the loop is dead or hung).

        Never waits for another command's Ack: an e-stop submitted while a Rearm waits for the MCU
        goes out immediately. Collect the Ack with :meth:`wait_ack` or :meth:`take_ack`."""
        if not self.alive:
            return 0
        with self._send_lock:
            self._next_id += 1
            cmd_id = self._next_id
            try:
                self._conn.send((cmd_id, command, time.monotonic()))
            except (BrokenPipeError, OSError):
                return 0
        return cmd_id

    def take_ack(self, cmd_id: int) -> Ack | None:
        """The Ack of ``cmd_id`` if it has arrived (never blocks; for an event loop to poll)."""
        if cmd_id in self._acks:
            return self._acks.pop(cmd_id)
        self._receive(0.0)
        return self._acks.pop(cmd_id, None)

    def wait_ack(self, cmd_id: int, name: str, timeout_s: float = 1.0) -> Ack:
        """Wait up to ``timeout_s`` for the Ack of a submitted command (failed Ack on a dead loop)."""
        deadline = time.monotonic() + timeout_s
        while cmd_id and (remaining := deadline - time.monotonic()) > 0:
            ack = self._acks.pop(cmd_id, None)
            if ack is not None:
                return ack
            if not self._receive(min(remaining, ACK_POLL_S)) or not (self.alive or cmd_id in self._acks):
                break
        return self._acks.pop(cmd_id, None) or self.no_ack(cmd_id, name, timeout_s)

    def no_ack(self, cmd_id: int, name: str, timeout_s: float) -> Ack:
        """The failed Ack of a command that got no answer: the loop is dead or hung, or it timed out."""
        if cmd_id == 0 or not self.alive:
            return self._dead_ack(name)
        return Ack(name, False, f"no acknowledgement within {timeout_s:.1f} s", self.last_state)

    def _receive(self, timeout_s: float) -> bool:
        """Move the Acks that arrive within ``timeout_s`` into ``_acks``; one reader at a time (others
        just wait a moment). False when the channel is closed."""
        if not self._recv_lock.acquire(timeout=timeout_s):
            return True
        try:
            while self._conn.poll(timeout_s):
                reply_id, ack = self._conn.recv()
                self.last_state = ack.state
                self._acks[reply_id] = ack
                timeout_s = 0.0
        except (EOFError, OSError):
            return False
        finally:
            self._recv_lock.release()
        return True

    def _dead_ack(self, name: str) -> Ack:
        if self._process.is_alive():
            return Ack(
                name,
                False,
                f"loop process is hung (no tick for {self.loop_heartbeat_age_s():.1f} s)",
                LoopState.FAULTED,
            )
        return Ack(name, False, f"loop process is not running (exit code {self._process.exitcode})", LoopState.FAULTED)

    def poll(self, timeout_s: float = 0.0) -> list[Telemetry]:
        """Telemetry batches received so far (waits up to ``timeout_s`` for the first)."""
        out: list[Telemetry] = []
        try:
            out.append(self._telemetry.get(timeout=timeout_s) if timeout_s > 0 else self._telemetry.get_nowait())
            while True:
                out.append(self._telemetry.get_nowait())
        except (queue.Empty, OSError, EOFError, ValueError):
            pass
        if out:
            self.last_state = out[-1].state
        return out

    def loop_heartbeat_age_s(self) -> float:
        return time.monotonic() - self._loop_beat.value

    def exit_description(self) -> str:
        """Why the loop is gone, in words: "killed by signal 9, SIGKILL", "exited with code 1",
        "hung (no tick for 2.3 s)", with the reason from its exit record when it lost its server."""
        if self._process.is_alive():
            return f"hung (no tick for {self.loop_heartbeat_age_s():.1f} s)"
        code = self._process.exitcode
        if code is not None and code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = "unknown signal"
            text = f"killed by signal {-code}, {name}"
        else:
            text = f"exited with code {code}"
        directory = self.config.exit_record_dir
        record = ExitRecord.read(directory, self.config.session_id) if directory else None
        if record is not None and record.reason:
            text += f"; it lost its server: {record.reason}"
        return text

    def close(self, timeout_s: float = 3.0) -> None:
        """Shut the loop down (zero torque, disarm) and reap the process."""
        if self.alive:
            self.send(Shutdown(), timeout_s=1.0)
            self._process.join(timeout_s)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(1.0)
        self._conn.close()
        self._telemetry.cancel_join_thread()
        self._telemetry.close()
