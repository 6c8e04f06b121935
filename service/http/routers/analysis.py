"""Stateless analysis of a table a user brings (e.g. a design run in EDEM)."""

from __future__ import annotations

from fastapi import APIRouter

from service.domain.analysis import analyse_table
from service.http.deps import Auth
from service.schemas.study import AnalysisPublic, TableAnalysisPublic, TableAnalysisRequest

router = APIRouter(tags=["analysis"])


@router.post("/analysis", response_model=TableAnalysisPublic, dependencies=Auth)
def analyse_design_table(body: TableAnalysisRequest) -> TableAnalysisPublic:
    """Screening or regression/ANOVA (with optional reduction and optimum for ``target``) of
    the rows given. Nothing is stored, but the computation costs the server's CPU, so it needs
    the token like a write; its size is bounded (rows, factors, model terms)."""
    out = analyse_table(body)
    return TableAnalysisPublic(analysis=AnalysisPublic(**out["analysis"]),
                               optimum=out.get("optimum"), optimum_text=out.get("optimum_text"))
