"""Real ``groundstation`` processes for tests: started on a pipe or a pseudo-terminal, always ended."""

from __future__ import annotations

import asyncio
import fcntl
import os
import signal
import struct
import subprocess
import sys
import termios
import threading
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path

from groundstation.server.client import StationClient
from groundstation.server.endpoint import station_listening

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 60.0


def groundstation(*args: str) -> list[str]:
    """The command line of ``groundstation ARGS`` from this tree."""
    return [sys.executable, "-m", "groundstation", *args]


@contextmanager
def process(cmd: list[str], output: Path, *, terminal: bool = False) -> Iterator[subprocess.Popen[bytes]]:
    """Run ``cmd`` (on a 100x30 pseudo-terminal when ``terminal``: the TUI), its output into ``output``; kill it
    at the end if still alive."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TERM": "xterm-256color"}
    drain: threading.Thread | None = None
    if terminal:
        master, slave = os.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
        proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, env=env, start_new_session=True)
        os.close(slave)
        drain = threading.Thread(target=_drain, args=(master, output), daemon=True)  # a full pty blocks the TUI
        drain.start()
    else:
        with output.open("wb") as out:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=env)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        if drain is not None:
            drain.join(timeout=5)


def _drain(fd: int, output: Path) -> None:
    with output.open("wb") as out:
        try:
            while data := os.read(fd, 65536):
                out.write(data)
        except OSError:  # EIO: every process on the terminal closed it
            pass
        finally:
            os.close(fd)


def gone(pid: int) -> bool:
    """The process ``pid`` ended (a zombie counts as ended)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


@contextmanager
def reaped(pids: list[int]) -> Iterator[list[int]]:
    """Processes a test did not start itself (the station a TUI started, its emulator): SIGKILL whichever of
    ``pids`` is still running at the end, so that a failing test leaves nothing behind."""
    try:
        yield pids
    finally:
        for pid in pids:
            if not gone(pid):
                os.kill(pid, signal.SIGKILL)


async def wait_listening(sock: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while not station_listening(sock):
        if time.monotonic() > deadline:
            raise AssertionError(f"no station listening on {sock} within {START_TIMEOUT_S:g} s")
        await asyncio.sleep(0.05)


@asynccontextmanager
async def served(mission: Path, tmp_path: Path) -> AsyncIterator[tuple[subprocess.Popen[bytes], Path]]:
    """``groundstation serve MISSION`` on a socket in ``tmp_path``, listening; (process, socket)."""
    sock = tmp_path / "station.sock"
    cmd = groundstation("serve", str(mission), "--socket", str(sock), "--log", str(tmp_path / "flight.jsonl"))
    with process(cmd, tmp_path / "serve.txt") as proc:
        await wait_listening(sock)
        yield proc, sock


@asynccontextmanager
async def attached(mission: Path, tmp_path: Path) -> AsyncIterator[StationClient]:
    """A client attached to ``groundstation serve MISSION`` (ended with the block)."""
    async with served(mission, tmp_path) as (_, sock), StationClient(sock) as client:
        yield client
