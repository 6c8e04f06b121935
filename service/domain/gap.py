"""Sim-to-real gap diagnoses run for the API: in a child process (``python -m
engine.gap.report``: the API process never loads the simulator), the reports kept under the
files folder (docs/gap.md)."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

from service.schemas.gap import GapDiagnosisCreate

log = logging.getLogger("service.http.routers.gap")
TIMEOUT_S = 1800.0


class DiagnosisTimeout(RuntimeError):
    """The child ran past :data:`TIMEOUT_S`."""


class DiagnosisFailed(RuntimeError):
    """The child failed; the message is the last line of its stderr."""


class DiagnosisRefused(ValueError):
    """The engine refused the request: ``field`` (dotted) and its message."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message


def _failed(proc: subprocess.CompletedProcess[str]) -> DiagnosisFailed:
    """The traceback to the log, its last line to the client."""
    log.error("gap diagnosis failed:\n%s", proc.stderr[-8000:])
    last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    return DiagnosisFailed(f"diagnosis failed: {last[-300:]}")


def run_diagnosis(body: GapDiagnosisCreate) -> dict[str, Any]:
    """The diagnosis report of ``body`` (synchronous: minutes)."""
    request = body.model_dump()
    for o in request["observations"]:  # a condition not given takes the test's default
        o["conditions"] = {k: v for k, v in o["conditions"].items() if v is not None}
    try:
        proc = subprocess.run([sys.executable, "-m", "engine.gap.report"],
                              input=json.dumps(request), capture_output=True, text=True,
                              timeout=TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        raise DiagnosisTimeout(f"diagnosis took over {TIMEOUT_S:g} s") from None
    try:
        out = json.loads(proc.stdout)
    except json.JSONDecodeError:
        raise _failed(proc) from None
    if proc.returncode == 2 and "error" in out:
        raise DiagnosisRefused(str(out.get("field", "")), out["error"])
    if proc.returncode != 0:
        raise _failed(proc)
    return out  # type: ignore[no-any-return]


def _folder(files_dir: Path) -> Path:
    folder = files_dir / "gap"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def store_report(files_dir: Path, report: dict[str, Any]) -> str:
    """Keep a report; its id."""
    ident = uuid.uuid4().hex[:12]
    (_folder(files_dir) / f"{ident}.json").write_text(json.dumps(report))
    return ident


def load_report(files_dir: Path, diagnosis_id: str) -> dict[str, Any] | None:
    """A kept report (None: no such id)."""
    if not diagnosis_id.isalnum() or len(diagnosis_id) > 32:
        return None
    path = _folder(files_dir) / f"{diagnosis_id}.json"
    if not path.exists():
        return None
    return json.loads(path.read_text())  # type: ignore[no-any-return]
