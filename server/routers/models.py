"""Estimator models the server can run, and the normative band for the report page."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query, status

from server.db.models import Participant
from server.deps import CurrentUser, DbSession, SettingsDep
from server.model_registry import models_for, personal_participant
from server.review import normative
from server.schemas import ROW_ID_MAX, ModelOut, NormativeOut

router = APIRouter(prefix="/api", tags=["models"])


class ModelListOut(ModelOut):
    """A model as listed: ``participant_id`` is the participant a personal model belongs to (else None)."""

    participant_id: int | None = None


@router.get("/models", response_model=list[ModelListOut])
def list_models(
    db: DbSession,
    user: CurrentUser,
    settings: SettingsDep,
    participant_id: int | None = Query(
        None, ge=1, le=ROW_ID_MAX, description="also list this participant's personal models, first"
    ),
) -> list[ModelListOut]:
    """The shared models, default first; with ``participant_id``, that participant's personal models
    (newest first) before them. Other participants' personal models are never listed."""
    if participant_id is not None and db.get(Participant, participant_id) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"participant {participant_id} not found")
    return [
        ModelListOut(
            model_id=m.model_id,
            kind=m.kind,
            fingerprint=m.fingerprint,
            created_utc=m.created_utc,
            metrics=m.metrics,
            is_default=m.is_default,
            participant_id=personal_participant(m, settings.models_dir),
        )
        for m in models_for(db, settings.models_dir, participant_id)
    ]


@router.get("/normative", response_model=NormativeOut)
def normative_band(
    user: CurrentUser,
    speed_mps: float = Query(0.65, gt=0.0, le=3.0, allow_inf_nan=False),
    height_m: float | None = Query(None, ge=0.5, le=2.5, allow_inf_nan=False),
) -> NormativeOut:
    """Ankle plantarflexor moment (Nm/kg) mean ± SD over the gait cycle at ``speed_mps`` (Schwartz 2008)."""
    return NormativeOut(**normative(speed_mps, height_m))
