"""Python client of the demcal API (httpx): typed methods for every resource.

    from service.client import Client
    with Client("http://127.0.0.1:8000") as c:
        sim = c.create_simulation(parameter_set="study-calibrated", replicates=3)
        sim = c.wait_simulation(sim.id)            # tqdm bar while it runs
        results = c.simulation_results(sim.id)     # list[engine.result.StackingResult]
        rows = c.simulation_rows(sim.id)           # pandas.DataFrame(rows)

Responses are parsed into the service's pydantic schemas; engine results into
:class:`engine.result.StackingResult`. HTTP errors raise :class:`ApiError` with the server's
detail (for a 422: the field and its allowed range).

Why this module is long: one typed method per endpoint of the API, each a thin wrapper;
split by resource, one SDK object would be scattered over modules.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel

from engine.result import StackingResult
from service.schemas import core as s
from service.schemas import gap as sg
from service.schemas import study as ss

M = TypeVar("M", bound=BaseModel)

DEFAULT_URL = "http://127.0.0.1:8000"
FINISHED = {"succeeded", "failed", "cancelled"}


class ApiError(RuntimeError):
    """A non-2xx answer; ``status_code`` and the decoded ``detail``."""

    def __init__(self, status_code: int, detail: Any):
        self.status_code, self.detail = status_code, detail
        super().__init__(f"HTTP {status_code}: {_describe(detail)}")


def _describe(detail: Any) -> str:
    if isinstance(detail, list):
        parts = []
        for item in detail:
            if isinstance(item, dict):
                loc = ".".join(str(x) for x in item.get("loc", []) if x != "body")
                allowed = item.get("allowed")
                rng = f" (allowed {allowed['low']:g}..{allowed['high']:g})" if allowed else ""
                parts.append(f"{loc}: {item.get('msg')}{rng}")
            else:
                parts.append(str(item))
        return "; ".join(parts)
    return str(detail)


class Client:
    """A demcal server at ``url`` (default ``DEMCAL_URL`` or http://127.0.0.1:8000)."""

    def __init__(self, url: str | None = None, token: str | None = None, timeout: float = 60.0,
                 transport: httpx.BaseTransport | None = None):
        self.url = (url or os.environ.get("DEMCAL_URL") or DEFAULT_URL).rstrip("/")
        token = token if token is not None else os.environ.get("DEMCAL_API_TOKEN")
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.url + "/v1", headers=headers, timeout=timeout,
                                  transport=transport)

    # -- plumbing --------------------------------------------------------------------------
    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """Send a request; raise :class:`ApiError` on a non-2xx answer."""
        r = self._http.request(method, path, **kwargs)
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail", r.text)
            except ValueError:
                detail = r.text
            raise ApiError(r.status_code, detail)
        return r

    def _get(self, path: str, schema: type[M], /, **params: Any) -> M:
        clean = {k: v for k, v in params.items() if v is not None}
        return schema.model_validate(self.request("GET", path, params=clean).json())

    def _post(self, path: str, schema: type[M], body: Any = None,
              idempotency_key: str | None = None) -> M:
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        r = self.request("POST", path, json=body if body is not None else {}, headers=headers)
        return schema.model_validate(r.json())

    def _bytes(self, path: str, **params: Any) -> bytes:
        clean = {k: v for k, v in params.items() if v is not None}
        return self.request("GET", path, params=clean).content

    # -- system ----------------------------------------------------------------------------
    def health(self) -> s.HealthPublic:
        return self._get("/health", s.HealthPublic)

    def queue(self) -> s.QueuePublic:
        return self._get("/queue", s.QueuePublic)

    def workers(self, include_stopped: bool = False) -> s.WorkersPublic:
        return self._get("/workers", s.WorkersPublic, include_stopped=include_stopped)

    def throughput(self, window_s: float = 3600.0) -> s.ThroughputPublic:
        return self._get("/throughput", s.ThroughputPublic, window_s=window_s)

    def wait_until_up(self, timeout: float = 30.0) -> s.HealthPublic:
        """Poll ``/health`` until the server answers."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                return self.health()
            except (httpx.TransportError, ApiError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    # -- parameter sets --------------------------------------------------------------------
    def parameter_specs(self) -> s.ParameterSpecsPublic:
        return self._get("/parameter-specs", s.ParameterSpecsPublic)

    def list_parameter_sets(self, name: str | None = None,
                            latest: bool = False) -> s.ParameterSetsPublic:
        return self._get("/parameter-sets", s.ParameterSetsPublic, name=name, latest=latest)

    def get_parameter_set(self, ref: str) -> s.ParameterSetPublic:
        """``ref``: 'name' (newest version) or 'name@version'."""
        return self._get(f"/parameter-sets/{ref}", s.ParameterSetPublic)

    def create_parameter_set(self, name: str, values: Mapping[str, float], description: str = "",
                             base: str | None = None) -> s.ParameterSetPublic:
        body = s.ParameterSetCreate(name=name, values=dict(values), description=description,
                                    base=base)
        return self._post("/parameter-sets", s.ParameterSetPublic, body.model_dump())

    # -- simulations -----------------------------------------------------------------------
    def create_simulation(self, parameter_set: str | None = "study-calibrated",
                          parameters: Mapping[str, float] | None = None, preset: str = "quick",
                          replicates: int = 1, seed: int = 0, force: bool = False,
                          model: Mapping[str, Any] | None = None,
                          overrides: Mapping[str, Any] | None = None,
                          idempotency_key: str | None = None,
                          target_se_deg: float | None = None,
                          max_replicates: int | None = None) -> s.SimulationPublic:
        """Queue a simulation: ``replicates`` seeds, or (``target_se_deg``) one job that adds
        seeds until the standard error of its mean angle is at most that many degrees."""
        body = {"parameter_set": parameter_set, "parameters": dict(parameters or {}),
                "preset": preset, "replicates": replicates, "seed": seed, "force": force,
                "model": dict(model) if model else None,
                "overrides": dict(overrides) if overrides else None}
        if target_se_deg is not None:
            body.update(target_se_deg=target_se_deg, max_replicates=max_replicates)
        return self._post("/simulations", s.SimulationPublic, body, idempotency_key)

    def list_simulations(self, skip: int = 0, limit: int = 100) -> s.SimulationsPublic:
        return self._get("/simulations", s.SimulationsPublic, skip=skip, limit=limit)

    def get_simulation(self, simulation_id: int) -> s.SimulationPublic:
        return self._get(f"/simulations/{simulation_id}", s.SimulationPublic)

    def cancel_simulation(self, simulation_id: int) -> s.SimulationPublic:
        return self._post(f"/simulations/{simulation_id}/cancel", s.SimulationPublic)

    def simulation_result_records(self, simulation_id: int) -> s.ResultsPublic:
        return self._get(f"/simulations/{simulation_id}/results", s.ResultsPublic)

    def simulation_results(self, simulation_id: int) -> list[StackingResult]:
        """The engine's result records of the finished replicates."""
        return [StackingResult.model_validate(r.payload)
                for r in self.simulation_result_records(simulation_id).data]

    def simulation_png(self, simulation_id: int, replicate: int = 0) -> bytes:
        return self._bytes(f"/simulations/{simulation_id}/pile.png", replicate=replicate)

    def simulation_rows(self, simulation_id: int) -> list[dict[str, Any]]:
        """One flat row per finished replicate (parameters, seed, angles), DataFrame-ready."""
        sim = self.get_simulation(simulation_id)
        return [result_row(r, simulation_id=sim.id)
                for r in self.simulation_results(simulation_id)]

    def wait_simulation(self, simulation_id: int, progress: bool = True,
                        timeout: float | None = None, poll: float = 1.0) -> s.SimulationPublic:
        """Block until every replicate finished; a tqdm bar shows the runs' progress."""
        return self._wait(lambda: self.get_simulation(simulation_id),
                          lambda sim: sim.jobs, f"simulation {simulation_id}", progress,
                          timeout, poll)

    # -- jobs ------------------------------------------------------------------------------
    def list_jobs(self, status: str | None = None, skip: int = 0,
                  limit: int = 100) -> s.JobsPublic:
        return self._get("/jobs", s.JobsPublic, status=status, skip=skip, limit=limit)

    def get_job(self, job_id: int) -> s.JobPublic:
        return self._get(f"/jobs/{job_id}", s.JobPublic)

    def job_events(self, job_id: int) -> s.JobEventsPublic:
        return self._get(f"/jobs/{job_id}/events", s.JobEventsPublic)

    def job_result(self, job_id: int) -> s.ResultPublic:
        return self._get(f"/jobs/{job_id}/result", s.ResultPublic)

    def job_png(self, job_id: int) -> bytes:
        return self._bytes(f"/jobs/{job_id}/pile.png")

    def cancel_job(self, job_id: int) -> s.JobPublic:
        return self._post(f"/jobs/{job_id}/cancel", s.JobPublic)

    def create_probe(self, duration_s: float = 0.0, fail_attempts: int = 0, label: str = "",
                     max_attempts: int | None = None) -> s.JobPublic:
        """Queue a probe job (no physics): checks that workers claim and finish jobs."""
        body = s.ProbeCreate(duration_s=duration_s, fail_attempts=fail_attempts, label=label,
                             max_attempts=max_attempts, priority=0)
        return self._post("/queue/probes", s.JobPublic, body.model_dump())

    def wait_jobs(self, job_ids: Iterable[int], progress: bool = True,
                  timeout: float | None = None, poll: float = 0.5) -> list[s.JobPublic]:
        ids = list(job_ids)
        out = self._wait(lambda: [self.get_job(i) for i in ids], lambda jobs: jobs,
                         f"{len(ids)} job(s)", progress, timeout, poll)
        return list(out)

    # -- studies ---------------------------------------------------------------------------
    def create_study(self, body: ss.StudyCreate | Mapping[str, Any],
                     idempotency_key: str | None = None) -> ss.StudyPublic:
        """Queue a design (``StudyCreate`` or the same as a dict)."""
        data = body.model_dump(mode="json") if isinstance(body, BaseModel) else dict(body)
        return self._post("/studies", ss.StudyPublic, data, idempotency_key)

    def list_studies(self, calibration_id: int | None = None) -> ss.StudiesPublic:
        return self._get("/studies", ss.StudiesPublic, calibration_id=calibration_id)

    def get_study(self, study_id: int) -> ss.StudyPublic:
        return self._get(f"/studies/{study_id}", ss.StudyPublic)

    def study_runs(self, study_id: int, response: str = "angle_deg") -> ss.StudyRunsPublic:
        return self._get(f"/studies/{study_id}/runs", ss.StudyRunsPublic, response=response)

    def study_rows(self, study_id: int) -> list[dict[str, Any]]:
        """The run sheet as flat rows (run, std, factor values, seed, status, angle)."""
        return [{"run": r.run_order, "std": r.std_order, **r.factors, "seed": r.seed,
                 "status": r.status, "angle_deg": r.angle_deg}
                for r in self.study_runs(study_id).data]

    def study_screening(self, study_id: int, alpha: float = 0.05,
                        method: str = "auto") -> ss.AnalysisPublic:
        return self._get(f"/studies/{study_id}/screening", ss.AnalysisPublic, alpha=alpha,
                         method=method)

    def study_analysis(self, study_id: int, model: str = "quadratic", reduce: str = "none",
                       alpha: float = 0.05, hierarchy: bool = True) -> ss.AnalysisPublic:
        return self._get(f"/studies/{study_id}/analysis", ss.AnalysisPublic, model=model,
                         reduce=reduce, alpha=alpha, hierarchy=hierarchy)

    def study_ascent(self, study_id: int, target: float) -> ss.AnalysisPublic:
        return self._get(f"/studies/{study_id}/ascent", ss.AnalysisPublic, target=target)

    def study_optimum(self, study_id: int, target: float, model: str = "quadratic",
                      reduce: str = "none", alpha: float = 0.05,
                      reference: str | None = None) -> ss.AnalysisPublic:
        return self._get(f"/studies/{study_id}/optimum", ss.AnalysisPublic, target=target,
                         model=model, reduce=reduce, alpha=alpha, reference=reference)

    def create_confirmation(self, study_id: int,
                            body: ss.ConfirmationCreate | Mapping[str, Any]
                            ) -> ss.ConfirmationPublic:
        data = body.model_dump(mode="json") if isinstance(body, BaseModel) else dict(body)
        return self._post(f"/studies/{study_id}/confirmations", ss.ConfirmationPublic, data)

    def get_confirmation(self, study_id: int, confirmation_id: int) -> ss.ConfirmationPublic:
        return self._get(f"/studies/{study_id}/confirmations/{confirmation_id}",
                         ss.ConfirmationPublic)

    def study_plot(self, study_id: int, kind: str, **params: Any) -> bytes:
        """PNG bytes of a study plot (``kind`` as ``engine.doe.plots.PLOT_KINDS``)."""
        return self._bytes(f"/studies/{study_id}/plots/{kind}.png", **params)

    def cancel_study(self, study_id: int) -> ss.StudyPublic:
        return self._post(f"/studies/{study_id}/cancel", ss.StudyPublic)

    def retry_study(self, study_id: int) -> ss.StudyPublic:
        return self._post(f"/studies/{study_id}/retry", ss.StudyPublic)

    # -- gap diagnoses ---------------------------------------------------------------------
    def create_gap_diagnosis(self, body: Mapping[str, Any]) -> sg.GapDiagnosisPublic:
        """Queue a sim-to-real gap diagnosis (docs/gap.md); answers at once, state ``queued``
        (``wait_gap_diagnosis`` for the report)."""
        return self._post("/gap-diagnoses", sg.GapDiagnosisPublic, dict(body))

    def get_gap_diagnosis(self, diagnosis_id: int) -> sg.GapDiagnosisPublic:
        return self._get(f"/gap-diagnoses/{diagnosis_id}", sg.GapDiagnosisPublic)

    def wait_gap_diagnosis(self, diagnosis_id: int, progress: bool = True,
                           timeout: float | None = None, poll: float = 1.0,
                           on_progress: Callable[[sg.GapDiagnosisPublic], None] | None = None
                           ) -> sg.GapDiagnosisPublic:
        """Block until the diagnosis is done or failed; a tqdm bar (the fraction of its steps,
        the step it finished last) or ``on_progress`` with each record meanwhile."""
        from tqdm.auto import tqdm

        deadline = None if timeout is None else time.monotonic() + timeout
        bar = tqdm(total=1.0, desc=f"gap diagnosis {diagnosis_id}", unit="",
                   bar_format="{l_bar}{bar}| [{elapsed}<{remaining}]{postfix}") \
            if progress else None
        try:
            while True:
                d = self.get_gap_diagnosis(diagnosis_id)
                if on_progress is not None:
                    on_progress(d)
                if bar is not None:
                    bar.n = round(d.progress.fraction, 3) if d.progress else 0.0
                    bar.set_postfix_str(d.progress.stage if d.progress else d.state,
                                        refresh=False)
                    bar.refresh()
                if d.state in ("done", "failed"):
                    return d
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"gap diagnosis {diagnosis_id} not finished after "
                                       f"{timeout} s")
                time.sleep(poll)
        finally:
            if bar is not None:
                bar.close()

    def wait_study(self, study_id: int, progress: bool = True, timeout: float | None = None,
                   poll: float = 1.0) -> ss.StudyPublic:
        """Block until every run of the study finished (a tqdm bar meanwhile)."""
        def jobs() -> list[s.JobPublic]:
            ids = [r.job_id for r in self.study_runs(study_id).data]
            running = {j.id: j for j in self.list_jobs(status="running", limit=1000).data}
            out = []
            for r in self.study_runs(study_id).data:
                out.append(running.get(r.job_id) or _job_stub(r.job_id, r.status))
            return out if ids else []

        self._wait(jobs, lambda js: js, f"study {study_id}", progress, timeout, poll)
        return self.get_study(study_id)

    # -- calibrations ----------------------------------------------------------------------
    def create_calibration(self, body: ss.CalibrationCreate | Mapping[str, Any] | None = None,
                           idempotency_key: str | None = None) -> ss.CalibrationPublic:
        data = (body.model_dump(mode="json") if isinstance(body, BaseModel)
                else dict(body or {}))
        return self._post("/calibrations", ss.CalibrationPublic, data, idempotency_key)

    def list_calibrations(self) -> ss.CalibrationsPublic:
        return self._get("/calibrations", ss.CalibrationsPublic)

    def get_calibration(self, calibration_id: int) -> ss.CalibrationPublic:
        return self._get(f"/calibrations/{calibration_id}", ss.CalibrationPublic)

    def calibration_decisions(self, calibration_id: int) -> list[ss.DecisionPublic]:
        r = self.request("GET", f"/calibrations/{calibration_id}/decisions")
        return [ss.DecisionPublic.model_validate(d) for d in r.json()]

    def override_decision(self, calibration_id: int, stage: str, value: Mapping[str, Any],
                          note: str = "") -> ss.DecisionPublic:
        """Replace a decision (``screening``, ``steepest_ascent``, ``box_behnken``,
        ``optimum``); the calibration continues from it."""
        return self._post(f"/calibrations/{calibration_id}/decisions/{stage}",
                          ss.DecisionPublic, {"value": dict(value), "note": note})

    def continue_calibration(self, calibration_id: int) -> ss.CalibrationPublic:
        return self._post(f"/calibrations/{calibration_id}/continue", ss.CalibrationPublic)

    def cancel_calibration(self, calibration_id: int) -> ss.CalibrationPublic:
        return self._post(f"/calibrations/{calibration_id}/cancel", ss.CalibrationPublic)

    def calibration_report(self, calibration_id: int) -> ss.CalibrationReport:
        return self._get(f"/calibrations/{calibration_id}/report", ss.CalibrationReport)

    def wait_calibration(self, calibration_id: int, progress: bool = True,
                         timeout: float | None = None, poll: float = 1.0,
                         on_stage: Callable[[ss.CalibrationPublic], None] | None = None
                         ) -> ss.CalibrationPublic:
        """Block until the calibration succeeded, failed, paused or was cancelled; one tqdm
        bar per stage; ``on_stage`` is called whenever the stage changes."""
        from tqdm.auto import tqdm

        deadline = None if timeout is None else time.monotonic() + timeout
        bar, stage = None, None
        try:
            while True:
                cal = self.get_calibration(calibration_id)
                if cal.stage != stage:
                    if bar is not None:
                        bar.close()
                        bar = None
                    if stage is not None and on_stage is not None:
                        on_stage(cal)
                    stage = cal.stage
                counts = cal.progress.get(cal.stage if cal.stage != "optimum" else "", {})
                if progress and counts.get("total"):
                    if bar is None:
                        bar = tqdm(total=counts["total"], desc=cal.stage, unit="run")
                    bar.total = counts["total"]  # a bayes calibration grows batch by batch
                    running = [j for j in self.list_jobs(status="running", limit=100).data
                               if j.progress is not None]
                    done = sum(counts.get(k, 0) for k in FINISHED)
                    frac = sum(j.progress.fraction for j in running if j.progress)
                    bar.n = round(min(done + frac, counts["total"]), 2)
                    bar.set_postfix_str(progress_text(running), refresh=False)
                    bar.refresh()
                if cal.status != "running":
                    if on_stage is not None and stage == cal.stage:
                        on_stage(cal)
                    return cal
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"calibration {calibration_id} not finished")
                time.sleep(poll)
        finally:
            if bar is not None:
                bar.close()

    def bayes_calibration(self, calibration_id: int) -> Any:
        """A ``method: bayes`` calibration's ask/tell object (``engine.calib``) rebuilt from its
        stored runs: the same surrogate as the server's, for plots or further questions."""
        from service.domain import bayes_workflow as bw

        cal = self.get_calibration(calibration_id)
        req = ss.CalibrationCreate(**cal.request)
        ref = bw.settings_of(req).reference
        calib = bw.calibration_for(req, None if ref is None else
                                   self.get_parameter_set(ref).values)
        for sid in cal.studies.values():
            rows = {t.name: self.study_runs(sid, response=t.name).data for t in calib.targets}
            bw.tell_study(calib, self.get_study(sid).design_info, rows)
        return calib

    # -- stateless analysis ----------------------------------------------------------------
    def analyse_table(self, body: ss.TableAnalysisRequest | Mapping[str, Any]
                      ) -> ss.TableAnalysisPublic:
        """Analyse a design table run elsewhere (e.g. EDEM); nothing is stored."""
        data = body.model_dump(mode="json") if isinstance(body, BaseModel) else dict(body)
        return self._post("/analysis", ss.TableAnalysisPublic, data)

    def wait(self, resource: Any, progress: bool = True, timeout: float | None = None,
             poll: float = 1.0) -> Any:
        """Wait for a simulation, study, calibration, gap diagnosis, job (or list of jobs)
        returned by this client; returns its final state. A tqdm bar shows progress meanwhile."""
        if isinstance(resource, s.SimulationPublic):
            return self.wait_simulation(resource.id, progress, timeout, poll)
        if isinstance(resource, ss.StudyPublic):
            return self.wait_study(resource.id, progress, timeout, poll)
        if isinstance(resource, ss.CalibrationPublic):
            return self.wait_calibration(resource.id, progress, timeout, poll)
        if isinstance(resource, sg.GapDiagnosisPublic):
            return self.wait_gap_diagnosis(resource.id, progress, timeout, poll)
        if isinstance(resource, s.JobPublic):
            return self.wait_jobs([resource.id], progress, timeout, poll)[0]
        if isinstance(resource, list) and all(isinstance(j, s.JobPublic) for j in resource):
            return self.wait_jobs([j.id for j in resource], progress, timeout, poll)
        raise TypeError(f"cannot wait for {type(resource).__name__}")

    # -- waiting ---------------------------------------------------------------------------
    def _wait(self, fetch: Callable[[], Any], jobs_of: Callable[[Any], list[s.JobPublic]],
              label: str, progress: bool, timeout: float | None, poll: float,
              done: Callable[[Any], bool] | None = None) -> Any:
        from tqdm.auto import tqdm

        deadline = None if timeout is None else time.monotonic() + timeout
        bar = None
        try:
            while True:
                obj = fetch()
                jobs = jobs_of(obj)
                if progress:
                    if bar is None:
                        bar = tqdm(total=max(len(jobs), 1), desc=label, unit="run",
                                   bar_format="{l_bar}{bar}| {n:.1f}/{total} [{elapsed}<"
                                              "{remaining}]{postfix}")
                    bar.total = max(len(jobs), 1)
                    bar.n = round(job_progress(jobs), 2)
                    bar.set_postfix_str(progress_text(jobs), refresh=False)
                    bar.refresh()
                finished = done(obj) if done else all(j.status in FINISHED for j in jobs)
                if finished:
                    return obj
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"{label} not finished after {timeout} s")
                time.sleep(poll)
        finally:
            if bar is not None:
                bar.close()

    @staticmethod
    def new_idempotency_key() -> str:
        return uuid.uuid4().hex


def _job_stub(job_id: int, status: str) -> s.JobPublic:
    from datetime import UTC, datetime

    return s.JobPublic(id=job_id, kind="stacking_angle", status=status,  # type: ignore[arg-type]
                       attempts=0, max_attempts=0, lease_owner=None, lease_expires_at=None,
                       progress=None, error=None, result_id=None, reused=False, worker_id=None,
                       simulation_id=None, created_at=datetime.now(UTC), started_at=None,
                       finished_at=None)


def job_progress(jobs: list[s.JobPublic]) -> float:
    """Finished jobs plus the fractions of the running ones."""
    total = 0.0
    for j in jobs:
        if j.status in FINISHED:
            total += 1.0
        elif j.status == "running" and j.progress is not None:
            total += max(0.0, min(1.0, j.progress.fraction))
    return total


def progress_text(jobs: list[s.JobPublic]) -> str:
    """'2 running, 3 queued | fill 0.41/1.20 s' style status for a bar's postfix."""
    counts: dict[str, int] = {}
    for j in jobs:
        counts[j.status] = counts.get(j.status, 0) + 1
    text = ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
    running = [j for j in jobs if j.status == "running" and j.progress is not None]
    if running:
        p = running[0].progress
        assert p is not None
        text += f" | {p.stage} {p.sim_time_s:.2f}/{p.sim_time_estimate_s:.2f} s"
    return text


def result_row(result: StackingResult, **extra: Any) -> dict[str, Any]:
    """A flat, DataFrame-ready row of one stacking-angle result."""
    row: dict[str, Any] = {**extra, "seed": result.seed, "preset": result.preset,
                           "angle_deg": result.angle_deg, "angle_sd_deg": result.angle_sd_deg,
                           "silhouette_deg": result.silhouette.mean_deg,
                           "height_ratio_angle_deg": result.height_ratio_angle_deg,
                           "pile_height_mm": result.pile_height_mm,
                           "n_in_pile": result.n_in_pile, "n_generated": result.n_generated,
                           "wall_s": result.wall_s, "engine_version": result.engine_version}
    row.update(result.parameters)
    return row
