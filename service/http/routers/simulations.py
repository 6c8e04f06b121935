"""Simulations: one parameter set on a preset, n replicates; status, progress, results, PNG."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.responses import FileResponse

from service.domain import simulations
from service.domain.views import (
    SimulationPages,
    earlier_request,
    fetch,
    result_public,
    results_of,
    simulation_public,
    simulation_rows,
    simulations_page_json,
    simulations_public,
)
from service.http.deps import DB, Auth, CurrentSettings, IdempotencyKey, Limit, ReadSession, Skip
from service.http.edge import Id
from service.http.routers.jobs import png_of
from service.schemas.core import (
    ResultsPublic,
    SimulationCreate,
    SimulationPublic,
    SimulationsPublic,
)
from service.store import queue
from service.store.models import Simulation

router = APIRouter(tags=["simulations"])


@router.post("/simulations", response_model=SimulationPublic,
             status_code=status.HTTP_201_CREATED, dependencies=Auth,
             responses={200: {"model": SimulationPublic,
                              "description": "replay of an earlier request (same key)"}})
def create_simulation(body: SimulationCreate, db: DB, settings: CurrentSettings,
                      response: Response,
                      idempotency_key: IdempotencyKey = None) -> SimulationPublic:
    """Queue ``replicates`` runs (seeds seed, seed+1, ...); identical stored runs are reused
    unless ``force``. With an ``Idempotency-Key`` header a repeated request returns the first
    one's simulation (200) instead of queueing again."""
    body_hash = queue.request_hash(body.model_dump(mode="json"))
    replication = simulations.checked_replication(body)  # 422 before anything is written
    with db.write_session() as session:
        earlier = earlier_request(session, Simulation, idempotency_key, body_hash)
        if earlier is not None:  # a replay: the first answer again
            response.status_code = status.HTTP_200_OK
            return simulation_public(session, earlier)
        sim = simulations.create_simulation(session, settings, body, replication,
                                            idempotency_key, body_hash)
        return simulation_public(session, sim)


@router.get("/simulations", response_model=SimulationsPublic)
def list_simulations(request: Request, session: ReadSession, skip: Skip = 0,
                     limit: Limit = 100) -> SimulationsPublic:
    """Simulations, newest first."""
    pages: SimulationPages = request.app.state.simulation_pages
    stamp, total = pages.stamp_and_count(session)
    key = (stamp, skip, limit)
    body = pages.get(key)
    if body is None:
        rows = simulation_rows(session, skip, limit)
        # the documented model is SimulationsPublic (response_model); the page is written
        # straight from the plain records, which already hold its types
        body = simulations_page_json(simulations_public(session, rows), total)
        pages.put(key, body)
    return Response(body, media_type="application/json")  # type: ignore[return-value]


def _get(session: ReadSession, simulation_id: int) -> Simulation:
    return fetch(session, Simulation, simulation_id, "simulation")


@router.get("/simulations/{simulation_id}", response_model=SimulationPublic)
def get_simulation(simulation_id: Id, session: ReadSession) -> SimulationPublic:
    """Status of every replicate (with its progress) and the summary of finished ones."""
    return simulation_public(session, _get(session, simulation_id))


@router.get("/simulations/{simulation_id}/results", response_model=ResultsPublic)
def get_simulation_results(simulation_id: Id, session: ReadSession) -> ResultsPublic:
    """The engine's result record of each finished replicate, in seed order."""
    _get(session, simulation_id)
    jobs = simulations.simulation_jobs(session, simulation_id)
    results = results_of(session, jobs)
    data = [result_public(results[j.id]) for j in jobs if j.id in results]
    return ResultsPublic(data=data, count=len(data))


@router.get("/simulations/{simulation_id}/pile.png", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}}}})
def get_simulation_png(simulation_id: Id, session: ReadSession,
                       replicate: Annotated[int, Query(ge=0, le=99)] = 0) -> FileResponse:
    """Side view of the pile (with the fitted flank lines) of one finished replicate."""
    _get(session, simulation_id)
    return png_of(simulations.replicate_result(session, simulation_id, replicate))


@router.post("/simulations/{simulation_id}/cancel", response_model=SimulationPublic,
             dependencies=Auth)
def cancel_simulation(simulation_id: Id, db: DB) -> SimulationPublic:
    """Cancel the replicates not yet finished (running ones stop at their next report)."""
    with db.write_session() as session:
        sim = _get(session, simulation_id)
        simulations.cancel_simulation(session, simulation_id)
        return simulation_public(session, sim)
