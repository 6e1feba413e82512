"""``GET /api/vocabulary``: loop states, fault codes, sources and session statuses with the dashboard's
words for each (server/vocabulary.py). Public: the dashboard loads it before sign-in, and it holds
nothing secret. It changes only with the server's code, so it is sent with an ETag and revalidated.
"""

from __future__ import annotations

import hashlib

from fastapi import APIRouter, Request, Response
from pydantic import BaseModel

from server import vocabulary as words
from server.schemas import FaultCode, LoopState, SourceName

router = APIRouter(prefix="/api", tags=["vocabulary"])


class Term(BaseModel):
    """One member of a vocabulary: ``name`` the dashboard's constant (``LoopState.ARMED``), ``value``
    the word that travels in JSON and the database (``armed``)."""

    name: str
    value: str


class LoopStateTerm(Term):
    label: str


class FaultTerm(Term):
    headline: str
    explanation: str


class SourceTerm(Term):
    label: str
    hint: str


class SessionStatusTerm(Term):
    ended: bool


class GenericFaultOut(BaseModel):
    headline: str
    explanation: str


class VocabularyOut(BaseModel):
    loop_states: list[LoopStateTerm]
    pausing_label: str
    fault_codes: list[FaultTerm]
    generic_fault: GenericFaultOut
    rearm_advice: str
    sources: list[SourceTerm]
    session_statuses: list[SessionStatusTerm]


def build_vocabulary() -> VocabularyOut:
    """Every member of every vocabulary, in its enum's order."""
    return VocabularyOut(
        loop_states=[LoopStateTerm(name=s.name, value=s.value, label=words.LOOP_STATE_LABELS[s]) for s in LoopState],
        pausing_label=words.PAUSING_LABEL,
        fault_codes=[
            FaultTerm(
                name=c.name, value=c.value, headline=words.FAULT_HEADLINES[c], explanation=words.FAULT_EXPLANATIONS[c]
            )
            for c in FaultCode
        ],
        generic_fault=GenericFaultOut(
            headline=words.GENERIC_FAULT_HEADLINE, explanation=words.GENERIC_FAULT_EXPLANATION
        ),
        rearm_advice=words.REARM_ADVICE,
        sources=[
            SourceTerm(name=s.name, value=s.value, label=words.SOURCE_TEXTS[s].label, hint=words.SOURCE_TEXTS[s].hint)
            for s in SourceName
        ],
        session_statuses=[
            SessionStatusTerm(name=s.upper(), value=s, ended=words.SESSION_ENDED[s]) for s in words.SESSION_STATUSES
        ],
    )


BODY: bytes = build_vocabulary().model_dump_json().encode()
ETAG: str = f'"{hashlib.sha256(BODY).hexdigest()[:32]}"'


@router.get("/vocabulary", response_model=VocabularyOut)
def vocabulary(request: Request) -> Response:
    """The vocabularies as JSON; ``304`` when the client's copy (``If-None-Match``) is current."""
    headers = {"ETag": ETAG, "Cache-Control": "no-cache"}
    sent = {tag.strip() for tag in request.headers.get("if-none-match", "").split(",")}
    if ETAG in sent or "*" in sent:
        return Response(status_code=304, headers=headers)
    return Response(BODY, media_type="application/json", headers=headers)
