"""The FastAPI application: routers under ``/v1``, error handlers, lifespan (DB + coordinator)."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI
from fastapi.routing import APIRoute

from service import __version__
from service.config import Settings, get_settings
from service.domain.coordinator import Coordinator
from service.domain.views import SimulationPages
from service.http.edge import EdgeMiddleware, FiniteJSONResponse, path_methods
from service.http.errors import install_handlers
from service.http.openapi import document_statuses
from service.http.routers import (
    analysis,
    calibrations,
    gap,
    jobs,
    parameter_sets,
    simulations,
    studies,
    system,
)
from service.store.db import Database

DESCRIPTION = """DEM calibration service. Simulations of the cylinder-lifting stacking-angle test
run as jobs in a SQLite queue served by worker processes; studies expand a design of experiments
into jobs and analyse the results; calibrations chain the whole workflow (screening -> steepest
ascent -> Box-Behnken -> optimum -> confirmation). Write endpoints need
`Authorization: Bearer <DEMCAL_API_TOKEN>` when the server sets a token."""


def _operation_id(route: APIRoute) -> str:
    """Clean operation ids (the function's name), so generated clients read well."""
    return route.name


def create_app(settings: Settings | None = None, coordinator: bool = True) -> FastAPI:
    """Build the app on ``settings`` (default: from the environment)."""
    settings = settings or get_settings()
    db = Database(settings.db_path, settings.busy_timeout_ms)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        db.create_all()
        settings.files_dir.mkdir(parents=True, exist_ok=True)
        coord = Coordinator(db, settings) if coordinator else None
        if coord is not None:
            coord.start()
        try:
            yield
        finally:
            if coord is not None:
                coord.stop()
            db.dispose()

    app = FastAPI(title="demcal", version=__version__, description=DESCRIPTION,
                  lifespan=lifespan, generate_unique_id_function=_operation_id,
                  default_response_class=FiniteJSONResponse)
    app.state.settings = settings
    app.state.db = db
    app.state.simulation_pages = SimulationPages()
    install_handlers(app)
    app.add_middleware(EdgeMiddleware, max_body_bytes=settings.max_body_bytes,
                       methods=path_methods(lambda: app.openapi()))
    v1 = APIRouter(prefix="/v1")
    modules = (system, parameter_sets, simulations, jobs, studies, calibrations, analysis, gap)
    for module in modules:
        v1.include_router(module.router)
    app.include_router(v1)
    document_statuses(app, [m.router for m in modules])
    return app


def app_from_env() -> FastAPI:
    """Factory for ``uvicorn --factory service.http.app:app_from_env``."""
    return create_app()
