"""Exception handlers: every bad request is a 4xx with a message, never a 5xx."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError

from server.review import ReviewError
from server.sessions.lifecycle import ParticipantBusy
from server.supervisor import SessionError

log = logging.getLogger(__name__)


def _validation_detail(exc: RequestValidationError) -> list[dict[str, object]]:
    out: list[dict[str, object]] = []
    for err in exc.errors():
        out.append({"loc": list(err.get("loc", ())), "msg": str(err.get("msg", "")), "type": str(err.get("type", ""))})
    return out


def install(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        # Echoing the raw input back could contain bytes that do not serialize; messages suffice.
        return JSONResponse({"detail": _validation_detail(exc)}, status.HTTP_422_UNPROCESSABLE_CONTENT)

    @app.exception_handler(SessionError)
    async def session_conflict(_: Request, exc: SessionError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_409_CONFLICT)

    @app.exception_handler(ParticipantBusy)
    async def participant_busy(_: Request, exc: ParticipantBusy) -> JSONResponse:
        return JSONResponse(
            {"detail": str(exc), "running_session_id": exc.running_session_id}, status.HTTP_409_CONFLICT
        )

    @app.exception_handler(ReviewError)
    async def review_conflict(_: Request, exc: ReviewError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_409_CONFLICT)

    @app.exception_handler(IntegrityError)
    async def integrity(_: Request, exc: IntegrityError) -> JSONResponse:
        log.info("integrity error: %s", exc)
        return JSONResponse({"detail": "conflicts with existing data"}, status.HTTP_409_CONFLICT)
