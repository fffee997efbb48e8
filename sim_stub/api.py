"""Python API for tests and tools: run a swarm in-process (own thread and event loop) or as a subprocess
(`python -m sim_stub`, driven over its control channel). Both are context managers that always clean up."""

from __future__ import annotations

import asyncio
import concurrent.futures
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Self

from sim_stub.control import ControlClient, dispatch
from sim_stub.swarm import SwarmConfig, SwarmEngine
from sim_stub.truth import VehicleTruth

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def exit_with_parent(parent_pid: int) -> None:
    """Have the kernel send this process SIGTERM when ``parent_pid`` (the process that started it) dies, however
    it dies (kill -9 included), and exit at once when it is already gone. Linux only; elsewhere a no-op.

    The signal comes when the parent's *thread* that started this process ends: start emulators from a thread
    that lives as long as the parent does (the main thread).
    """
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG)")
    if os.getppid() != parent_pid:  # it died before the request took effect
        sys.exit(0)


class SwarmHandle:
    """What both forms offer: truth, faults, parameters, statistics."""

    config: SwarmConfig

    def _call(self, op: str, **fields: Any) -> Any:
        raise NotImplementedError

    @property
    def system_ids(self) -> list[int]:
        return [self.config.system_id_offset + i + 1 for i in range(self.config.count)]

    @property
    def gcs_ports(self) -> list[int]:
        """UDP port each vehicle sends to (where a ground station listens: udpin://127.0.0.1:<port>)."""
        return [self.config.gcs_base_port + i for i in range(self.config.count)]

    def truth(self) -> list[VehicleTruth]:
        """Ground truth of every vehicle, ordered by system id."""
        return [VehicleTruth.from_dict(d) for d in self._call("truth")]

    def vehicle(self, system_id: int) -> VehicleTruth:
        """Ground truth of one vehicle."""
        for t in self.truth():
            if t.system_id == system_id:
                return t
        raise ValueError(f"no vehicle with system id {system_id}")

    def inject(self, system_id: int, fault: str, **params: float | str) -> None:
        """Apply a fault at runtime (see sim_stub.FAULTS), e.g. inject(2, "packet_loss", up_pct=20)."""
        self._call("inject", system_id=system_id, fault=fault, params=params)

    def set_param(self, system_id: int, name: str, value: float) -> None:
        """Set a PX4 parameter of one vehicle."""
        self._call("set_param", system_id=system_id, name=name, value=value)

    def statistics(self) -> dict[str, float]:
        """Tick lateness (ms) and message counters."""
        return self._call("statistics")

    def reset_statistics(self) -> None:
        self._call("reset_statistics")

    def events(self) -> list[tuple[float, int, str]]:
        """Emulator log: (time_s, system_id, text)."""
        return [tuple(e) for e in self._call("events")]

    def wait_until(self, predicate: Callable[[list[VehicleTruth]], bool], timeout_s: float,
                   what: str = "condition") -> list[VehicleTruth]:
        """Poll truth until predicate(truth) holds; TimeoutError (with the last truth) otherwise."""
        deadline = time.monotonic() + timeout_s
        while True:
            truth = self.truth()
            if predicate(truth):
                return truth
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what} not reached in {timeout_s} s; truth: {truth}")
            time.sleep(0.05)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        raise NotImplementedError


class Swarm(SwarmHandle):
    """An emulated swarm in this process, on its own thread and event loop. Starts on construction."""

    def __init__(self, config: SwarmConfig | None = None, **overrides: Any) -> None:
        self.config = config or SwarmConfig(**overrides)
        self._loop = asyncio.new_event_loop()
        self._engine: SwarmEngine | None = None
        ready: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._thread = threading.Thread(target=self._main, args=(ready,), name="sim_stub", daemon=True)
        self._thread.start()
        try:
            ready.result(timeout=30)
        except BaseException:
            self._thread.join(timeout=5)
            raise

    def _main(self, ready: concurrent.futures.Future[None]) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._run(ready))
        finally:
            self._loop.close()

    async def _run(self, ready: concurrent.futures.Future[None]) -> None:
        try:
            engine = SwarmEngine(self.config)
            await engine.open()
        except BaseException as exc:  # noqa: BLE001 - handed to the starting thread
            ready.set_exception(exc)
            return
        self._engine = engine
        ready.set_result(None)
        try:
            await engine.run()
        finally:
            engine.close()

    @property
    def link_path(self) -> str:
        """Where a ground station reaches the shared link (``config.link`` other than udp), e.g. the pty's path."""
        return self.run_in_loop(lambda: self.engine.shared.path if self.engine.shared is not None else "")

    @property
    def engine(self) -> SwarmEngine:
        """The engine (touch it only through run_in_loop)."""
        assert self._engine is not None
        return self._engine

    def run_in_loop(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Call fn(*args, **kwargs) in the emulator's thread and return its result."""
        future: concurrent.futures.Future[Any] = concurrent.futures.Future()

        def call() -> None:
            try:
                future.set_result(fn(*args, **kwargs))
            except BaseException as exc:  # noqa: BLE001 - handed to the calling thread
                future.set_exception(exc)

        self._loop.call_soon_threadsafe(call)
        return future.result(timeout=10)

    def _call(self, op: str, **fields: Any) -> Any:
        return self.run_in_loop(dispatch, self.engine, {"op": op, **fields})

    def stop(self) -> None:
        """Stop the engine, close its sockets, join the thread (idempotent)."""
        if self._thread.is_alive() and self._engine is not None:
            self._loop.call_soon_threadsafe(self._engine.stop)
        self._thread.join(timeout=10)


def config_to_args(config: SwarmConfig) -> list[str]:
    """Command-line arguments of `python -m sim_stub` for a config."""
    home = config.home
    args = ["--vehicles", str(config.count), "--gcs-base-port", str(config.gcs_base_port),
            "--vehicle-base-port", str(config.vehicle_base_port), "--sysid-offset", str(config.system_id_offset),
            "--home", f"{home.lat_deg},{home.lon_deg},{home.alt_m}", "--rates", config.profile,
            "--physics-hz", str(config.physics_hz), "--gps-delay", str(config.gps_lock_delay_s)]
    if config.layout_ne_m is not None:
        args += ["--layout", ";".join(f"{n},{e}" for n, e in config.layout_ne_m)]
    else:
        args += ["--layout", f"line:{config.line_spacing_m}"]
    if config.ground_alt_m is not None:
        args += ["--ground-alt", ",".join(str(up) for up in config.ground_alt_m)]
    for name, value in config.params.items():
        args += ["--param", f"{name}={value}"]
    for spec in config.faults:
        detail = ",".join(f"{k}={v}" for k, v in spec.params.items())
        args += ["--fault", f"{spec.system_id or 'all'}:{spec.fault}" + (f":{detail}" if detail else "")]
    if config.truth_log:
        args += ["--truth-log", config.truth_log, "--truth-log-hz", str(config.truth_log_hz)]
    if config.seed is not None:
        args += ["--seed", str(config.seed)]
    args += ["--response", config.response_arg()]
    if config.estimate_errors is not None:
        args.append("--estimate-errors" if config.estimate_errors else "--no-estimate-errors")
    args += ["--link", config.link]  # a signing key goes in the environment (SwarmProcess), never on a command line
    return args


class SwarmProcess(SwarmHandle):
    """An emulated swarm in a child process (`python -m sim_stub`), driven over its control channel; the child
    exits when this process dies (:func:`exit_with_parent`)."""

    def __init__(self, config: SwarmConfig | None = None, **overrides: Any) -> None:
        self.config = config or SwarmConfig(**overrides)
        cmd = [sys.executable, "-m", "sim_stub", *config_to_args(self.config), "--control-port", "0",
               "--parent-pid", str(os.getpid())]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        if self.config.signing_key is not None:
            env["SIM_STUB_SIGNING_KEY"] = self.config.signing_key.hex()
        self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True, env=env)
        self.ready_lines: list[str] = []
        self.log_lines: deque[str] = deque(maxlen=500)  # the child's stderr (its event log), latest last
        self._drain = threading.Thread(target=self._drain_stderr, daemon=True)
        self._drain.start()
        self._client: ControlClient | None = None
        try:
            self._client = ControlClient(self._wait_ready())
        except BaseException:
            self.stop()
            raise

    def _drain_stderr(self) -> None:
        assert self._proc.stderr is not None
        for line in self._proc.stderr:
            self.log_lines.append(line.rstrip())

    def _wait_ready(self) -> int:
        assert self._proc.stdout is not None
        for line in self._proc.stdout:
            self.ready_lines.append(line.rstrip())
            if line.startswith("control "):
                return int(line.rsplit(":", 1)[1])
        self._proc.wait(timeout=10)
        self._drain.join(timeout=5)
        raise RuntimeError(f"sim_stub exited with {self._proc.returncode}: " + "\n".join(self.log_lines))

    @property
    def pid(self) -> int:
        return self._proc.pid

    @property
    def returncode(self) -> int | None:
        """Exit status once stopped (0 after a clean SIGTERM shutdown), None while running."""
        return self._proc.poll()

    def _call(self, op: str, **fields: Any) -> Any:
        if self._client is None:
            raise ConnectionError("emulator not running")
        return self._client.call(op, **fields)

    def stop(self) -> None:
        """SIGTERM the child, wait (kill after 10 s), close pipes (idempotent)."""
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._drain.join(timeout=5)
        for pipe in (self._proc.stdout, self._proc.stderr):
            if pipe:
                pipe.close()
