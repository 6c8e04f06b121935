"""The local worker pool that ``demcal serve`` starts: N ``python -m worker`` processes.

Each worker is a separate process (its own interpreter and numba state) on the same SQLite file.
A supervisor thread restarts a worker that dies unexpectedly; its job, if any, is reclaimed by the
queue once the lease expires.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from service.config import Settings

log = logging.getLogger("demcal.pool")

_REPO_ROOT = Path(__file__).resolve().parents[2]


def worker_command() -> list[str]:
    return [sys.executable, "-m", "worker"]


def worker_env(settings: Settings) -> dict[str, str]:
    """The environment of a worker process: ours plus the settings as ``DEMCAL_*``."""
    env = dict(os.environ)
    env.update(settings.to_env())
    env["DEMCAL_DB_PATH"] = str(Path(settings.db_path).resolve())
    env["DEMCAL_DATA_DIR"] = str(settings.files_dir.resolve())
    env["DEMCAL_PARENT_PID"] = str(os.getpid())  # workers stop when this process is gone
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(_REPO_ROOT), env.get("PYTHONPATH", "")) if p
    )
    return env


class WorkerPool:
    """Start, supervise and stop ``size`` local worker processes."""

    def __init__(self, settings: Settings, size: int | None = None, restart: bool = True,
                 max_backoff_seconds: float = 60.0):
        self.settings = settings
        self.size = settings.workers if size is None else size
        self.restart = restart
        self.max_backoff_seconds = max_backoff_seconds
        self.processes: list[subprocess.Popen[bytes]] = []
        self.restarts = 0
        self._stopping = threading.Event()
        self._supervisor: threading.Thread | None = None

    def start(self) -> None:
        for _ in range(self.size):
            self.processes.append(self._spawn())
        if self.restart and self.size:
            self._supervisor = threading.Thread(target=self._supervise, daemon=True,
                                                name="pool-supervisor")
            self._supervisor.start()
        log.info("started %d worker process(es)", self.size)

    def _spawn(self) -> subprocess.Popen[bytes]:
        return subprocess.Popen(worker_command(), env=worker_env(self.settings), cwd=_REPO_ROOT)

    def _supervise(self) -> None:
        # a worker that keeps dying (broken engine, bad settings) is restarted after a delay
        # that doubles each time, up to max_backoff_seconds; one that ran a minute resets it
        n = len(self.processes)
        delay = [0.0] * n
        due = [0.0] * n
        started = [time.monotonic()] * n
        while not self._stopping.wait(0.5):
            t = time.monotonic()
            for i, proc in enumerate(self.processes):
                if proc.poll() is None or self._stopping.is_set():
                    continue
                if due[i] == 0.0:
                    ran = t - started[i]
                    delay[i] = 1.0 if ran >= 60 or delay[i] == 0.0 else min(
                        delay[i] * 2, self.max_backoff_seconds)
                    due[i] = t + delay[i]
                    log.warning("worker pid %d exited with %s; restarting in %.0f s", proc.pid,
                                proc.returncode, delay[i])
                if t >= due[i]:
                    self.processes[i] = self._spawn()
                    self.restarts += 1
                    started[i], due[i] = time.monotonic(), 0.0

    def stop(self, timeout: float = 10.0) -> None:
        """SIGTERM every worker (each releases its job), then SIGKILL stragglers.

        The supervisor is stopped and joined first, so it cannot respawn a worker afterwards.
        """
        self._stopping.set()
        if self._supervisor is not None:
            self._supervisor.join()
            self._supervisor = None
        for proc in self.processes:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.processes:
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.processes.clear()
