"""A dataset folder (docs/data-format.md): ``participants.csv`` plus one folder of trial files per participant."""

from __future__ import annotations

import csv
import io
import math
import numbers
import re
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import astuple, dataclass
from pathlib import Path

import pandas as pd

from estimator.data.trial import (
    TRIAL_SUFFIXES,
    TrialFormatError,
    atomic_write_bytes,
    is_trial_file,
    read_trial,
    row_label,
    trial_id_of,
)
from estimator.runtime import channels
from estimator.runtime.body_size import HEIGHT_RANGE_M

PARTICIPANTS_FILE = "participants.csv"

# Plausible ranges (inclusive) of the numeric participant fields.
BODY_MASS_RANGE_KG: tuple[float, float] = (20.0, 250.0)
SPEED_RANGE_MPS: tuple[float, float] = (0.1, 3.0)

NUMERIC_FIELDS = frozenset({"body_mass_kg", "height_m", "comfortable_speed_mps"})

# Participant ids name folders, so they are restricted to portable file-name characters.
PARTICIPANT_ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class DatasetError(TrialFormatError):
    """A dataset folder or its ``participants.csv`` breaks docs/data-format.md."""


@dataclass(frozen=True)
class Participant:
    """One row of ``participants.csv``."""

    participant_id: str
    cohort: str
    body_mass_kg: float
    height_m: float
    paretic_side: str
    comfortable_speed_mps: float

    def __post_init__(self) -> None:
        problem = participant_problem(self.__dict__)
        if problem is not None:
            column, message = problem
            raise DatasetError(f"participant {self.participant_id!r}, column {column}: {message}")

    @property
    def instrumented_side(self) -> str:
        """The paretic leg, or the left one for unimpaired participants (docs/data-format.md)."""
        return "left" if self.paretic_side == "none" else self.paretic_side


def _range_problem(value: float, bounds: tuple[float, float], unit: str) -> str | None:
    if not math.isfinite(value) or not bounds[0] <= value <= bounds[1]:
        return f"{value:g} is outside {bounds[0]:g} to {bounds[1]:g} {unit}"
    return None


def participant_problem(fields: Mapping[str, object]) -> tuple[str, str] | None:
    """The first (column, message) that makes a participant's fields invalid, or None."""
    pid, cohort, side = fields["participant_id"], fields["cohort"], fields["paretic_side"]
    if not isinstance(pid, str) or not PARTICIPANT_ID_PATTERN.match(pid):
        return "participant_id", (
            f"{pid!r} must be 1-64 letters, digits, '_', '-' or '.', starting with a letter or digit"
        )
    if cohort not in channels.COHORTS:
        return "cohort", f"{cohort!r} must be one of {', '.join(channels.COHORTS)}"
    if side not in channels.PARETIC_SIDES:
        return "paretic_side", f"{side!r} must be one of {', '.join(channels.PARETIC_SIDES)}"
    if cohort == "post_stroke" and side == "none":
        return "paretic_side", "a post_stroke participant needs a paretic side (left or right)"
    if cohort == "unimpaired" and side != "none":
        return "paretic_side", f"an unimpaired participant has paretic_side none, not {side!r}"
    for column, bounds, unit in (
        ("body_mass_kg", BODY_MASS_RANGE_KG, "kg"),
        ("height_m", HEIGHT_RANGE_M, "m"),
        ("comfortable_speed_mps", SPEED_RANGE_MPS, "m/s"),
    ):
        value = fields[column]
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return column, f"{value!r} is not a number"
        problem = _range_problem(float(value), bounds, unit)
        if problem:
            return column, problem
    return None


def _parse_number(text: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise DatasetError(f"{where}: {text!r} is not a number") from None


def read_participants(dataset_dir: str | Path) -> list[Participant]:
    """Read and validate ``DATASET/participants.csv``."""
    path = Path(dataset_dir) / PARTICIPANTS_FILE
    if not path.is_file():
        raise DatasetError(f"{path}: not found; a dataset folder needs {PARTICIPANTS_FILE}")
    with open(path, encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise DatasetError(f"{path}: the file is empty")
    header = [h.strip() for h in rows[0]]
    duplicates = sorted(c for c, count in Counter(header).items() if count > 1)
    missing = [c for c in channels.PARTICIPANT_COLUMNS if c not in header]
    unknown = [c for c in header if c not in channels.PARTICIPANT_COLUMNS]
    for kind, names in (("duplicate", duplicates), ("missing", missing), ("unknown", unknown)):
        if names:
            raise DatasetError(
                f"{path}: {kind} column(s) {', '.join(names)}; the columns are {', '.join(channels.PARTICIPANT_COLUMNS)}"
            )
    participants: list[Participant] = []
    seen: dict[str, int] = {}
    for i, row in enumerate(rows[1:]):
        if not any(cell.strip() for cell in row):
            continue
        where = f"{path}: {row_label(i)}"
        if len(row) != len(header):
            raise DatasetError(f"{where}: expected {len(header)} fields, found {len(row)}")
        cells = {h: cell.strip() for h, cell in zip(header, row, strict=True)}
        numbers = {
            c: _parse_number(cells[c], f"{where}, column {c}")
            for c in channels.PARTICIPANT_COLUMNS
            if c in NUMERIC_FIELDS
        }
        fields: dict[str, str | float] = {c: numbers.get(c, cells[c]) for c in channels.PARTICIPANT_COLUMNS}
        problem = participant_problem(fields)
        if problem is not None:
            column, message = problem
            raise DatasetError(f"{where}, column {column}: {message}")
        pid = cells["participant_id"]
        if pid in seen:
            raise DatasetError(f"{where}, column participant_id: {pid!r} repeats data row {seen[pid] + 1}")
        seen[pid] = i
        participants.append(
            Participant(
                participant_id=pid,
                cohort=cells["cohort"],
                body_mass_kg=numbers["body_mass_kg"],
                height_m=numbers["height_m"],
                paretic_side=cells["paretic_side"],
                comfortable_speed_mps=numbers["comfortable_speed_mps"],
            )
        )
    return participants


def write_participants(dataset_dir: str | Path, participants: Iterable[Participant]) -> None:
    """Write ``participants.csv`` atomically, sorted by id; ids must be unique."""
    rows = sorted(participants, key=lambda p: p.participant_id)
    ids = [p.participant_id for p in rows]
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        raise DatasetError(f"{Path(dataset_dir) / PARTICIPANTS_FILE}: repeated participant_id {', '.join(repeated)}")
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(channels.PARTICIPANT_COLUMNS)
    for p in rows:
        writer.writerow(f"{v:g}" if isinstance(v, float) else v for v in astuple(p))
    atomic_write_bytes(Path(dataset_dir) / PARTICIPANTS_FILE, buffer.getvalue().encode())


def upsert_participant(dataset_dir: str | Path, participant: Participant) -> None:
    """Add ``participant`` to the dataset's ``participants.csv``, replacing a row with the same id."""
    path = Path(dataset_dir) / PARTICIPANTS_FILE
    existing = read_participants(dataset_dir) if path.exists() else []
    others = [p for p in existing if p.participant_id != participant.participant_id]
    write_participants(dataset_dir, [*others, participant])


class Dataset:
    """Read access to a dataset folder; every participant folder must have a participants.csv row."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise DatasetError(f"{self.path}: not a dataset folder")
        self.participants: list[Participant] = read_participants(self.path)
        self._by_id = {p.participant_id: p for p in self.participants}
        strays = sorted(
            d.name
            for d in self.path.iterdir()
            if d.is_dir() and not d.name.startswith(".") and d.name not in self._by_id
        )
        if strays:
            raise DatasetError(f"{self.path}: folder(s) {', '.join(strays)} have no row in {PARTICIPANTS_FILE}")

    def participant(self, participant_id: str) -> Participant:
        try:
            return self._by_id[participant_id]
        except KeyError:
            raise DatasetError(f"{self.path / PARTICIPANTS_FILE}: no participant {participant_id!r}") from None

    def trial_paths(self, participant_id: str) -> list[Path]:
        """The participant's trial files (``.csv`` and ``.csv.gz``), sorted by trial id."""
        self.participant(participant_id)
        folder = self.path / participant_id
        if not folder.is_dir():
            return []
        paths = [p for p in folder.iterdir() if is_trial_file(p)]
        ids = [trial_id_of(p) for p in paths]
        repeated = sorted({i for i in ids if ids.count(i) > 1})
        if repeated:
            raise DatasetError(f"{folder}: trial(s) {', '.join(repeated)} exist as both .csv and .csv.gz")
        return sorted(paths, key=trial_id_of)

    def trial_ids(self, participant_id: str) -> list[str]:
        return [trial_id_of(p) for p in self.trial_paths(participant_id)]

    def trial_path(self, participant_id: str, trial_id: str) -> Path:
        for path in self.trial_paths(participant_id):
            if trial_id_of(path) == trial_id:
                return path
        raise DatasetError(
            f"{self.path / participant_id}: no trial {trial_id!r} "
            f"(looked for {', '.join(trial_id + s for s in TRIAL_SUFFIXES)})"
        )

    def read_trial(self, participant_id: str, trial_id: str) -> pd.DataFrame:
        return read_trial(self.trial_path(participant_id, trial_id))

    def __repr__(self) -> str:
        return f"Dataset({str(self.path)!r}, {len(self.participants)} participants)"
