"""Real processes for tests and demos: a uvicorn server and standalone workers on one SQLite file.

Nothing here is mocked: :class:`ServerProcess` runs ``python -m service.cli serve`` and
:class:`WorkerProcess` runs ``python -m worker`` as subprocesses with ``DEMCAL_*`` settings.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

from service.client import Client

REPO_ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def process_env(db_path: Path, **settings: Any) -> dict[str, str]:
    """Our environment plus ``DEMCAL_DB_PATH`` and ``DEMCAL_<NAME>`` for each setting."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("DEMCAL_")}
    env["DEMCAL_DB_PATH"] = str(db_path)
    for name, value in settings.items():
        if value is not None:
            env[f"DEMCAL_{name.upper()}"] = str(value).lower() if isinstance(value, bool) else str(
                value)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH", ""))
                                        if p)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


class _Proc:
    def __init__(self, args: list[str], env: dict[str, str], log_path: Path):
        self.args, self.env, self.log_path = args, env, log_path
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    def start(self) -> _Proc:
        self._log = open(self.log_path, "ab")  # noqa: SIM115 (closed in stop)
        # its own process group, so that stop() can also end whatever it started
        self.proc = subprocess.Popen(self.args, env=self.env, cwd=REPO_ROOT, stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        return self

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill9(self) -> None:
        """SIGKILL: no cleanup at all, as a crash would leave things."""
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def stop(self, timeout: float = 20.0) -> int | None:
        """SIGTERM, wait, then SIGKILL."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        try:  # anything of its group still running (a pool worker) goes too
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.proc.returncode

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


class ServerProcess(_Proc):
    """``demcal serve`` in a subprocess on a free port; ``workers=0`` for none."""

    def __init__(self, db_path: Path, workers: int = 0, port: int | None = None,
                 log_path: Path | None = None, **settings: Any):
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = process_env(db_path, port=self.port, workers=workers, **settings)
        super().__init__([sys.executable, "-m", "service.cli", "serve"], env,
                         log_path or db_path.with_name(f"server-{self.port}.log"))
        self.token = settings.get("api_token")

    def start(self, timeout: float = 60.0) -> ServerProcess:
        super().start()
        deadline = time.monotonic() + timeout
        with Client(self.url, token=self.token) as c:
            while True:
                try:
                    c.health()
                    return self
                except Exception:
                    if not self.alive():
                        raise RuntimeError("server exited:\n" + self.log()) from None
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)

    def client(self, **kwargs: Any) -> Client:
        kwargs.setdefault("token", self.token)
        return Client(self.url, **kwargs)


class WorkerProcess(_Proc):
    """``python -m worker`` in a subprocess."""

    _count = 0

    def __init__(self, db_path: Path, log_path: Path | None = None, **settings: Any):
        WorkerProcess._count += 1
        env = process_env(db_path, **settings)
        super().__init__([sys.executable, "-m", "worker"], env,
                         log_path or db_path.with_name(f"worker-{WorkerProcess._count}.log"))
