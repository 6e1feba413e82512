"""Format ``c3d``: Vicon Plug-in Gait (PiG) gait-lab recordings, read with ``ezc3d``.

One c3d file gives one trial per imported leg (``--side left|right|both``): virtual IMUs on the
thigh, shank and foot from PiG's segment frames (:mod:`estimator.virtual_imu`), the PiG sagittal
ankle moment as ground truth, the vertical GRF of the force plates that foot stands on alone,
stance from the file's gait events, ``gt_valid`` (swing, or stance on one plate alone), the PiG
ankle angle as the encoder, and the walking speed from the pelvis markers. A right leg is
mirrored into a left-leg trial. Every choice is documented in docs/data-format.md ("c3d").
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any, Literal

import ezc3d
import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfiltfilt
from scipy.spatial.transform import Rotation

from estimator import channels, virtual_imu
from estimator.dataset import (
    BODY_MASS_RANGE_KG,
    PARTICIPANT_ID_PATTERN,
    Participant,
    upsert_participant,
)
from estimator.importers.common import ImportFormatError, ImportResult, gt_valid_on_grid
from estimator.preprocess import align_streams, resample_block, valid_runs
from estimator.trial import validate_trial, write_trial

Side = Literal["left", "right"]
SIDES: tuple[Side, ...] = ("left", "right")
SIDE_PREFIX: dict[str, str] = {"left": "L", "right": "R"}
EVENT_CONTEXT: dict[str, str] = {"left": "Left", "right": "Right"}

# PiG segments (prefix + O/A/L/P) behind each virtual sensor. The shank sensor uses the tibia
# frame with tibial torsion (``TI``), whose anterior axis follows the ankle's flexion axis, as an exo
# cuff aligned with the ankle joint does.
PIG_SEGMENTS: dict[str, str] = {"thigh": "FE", "shank": "TI", "foot": "FO"}
AXIS_POINTS: tuple[str, ...] = ("O", "A", "L", "P")
# Where the sensor sits: this fraction of the way from the segment origin to its P end point (the
# P axis is drawn at segment length): mid-thigh and mid-shank; mid-foot on the dorsum between the
# toe (the foot origin) and the ankle.
SENSOR_FRACTION_ALONG_P: float = 0.5
PELVIS_MARKERS: tuple[str, ...] = ("LASI", "RASI", "LPSI", "RPSI")
FOOTPRINT_MARKERS: tuple[str, ...] = ("HEE", "TOE", "ANK")

G_MPS2: float = virtual_imu.GRAVITY_MPS2
# Gaps up to this long are filled by cubic-spline interpolation; longer ones are not.
MAX_FILLED_GAP_S: float = 0.1
# Ground truth is invalid this long either side of an unfilled gap of the moment.
GAP_MARGIN_S: float = 0.05
# A trial must keep at least this long a stretch with all its inputs present.
MIN_TRIAL_S: float = 1.0
# The trial is walking only if the pelvis moves at least this far.
MIN_WALK_DISTANCE_MM: float = 500.0
# A foot point within this distance outside a plate's edge still touches it: the markers sit on the
# foot's outline (heel, malleolus) or up to about half a forefoot's width inside it (TOE).
TOUCH_MARGIN_MM: float = 40.0
# The toe tip lies about this far beyond the TOE marker (2nd metatarsal head) along heel → toe.
TOE_TIP_MM: float = 50.0
# Without events, a foot counts as possibly on the ground where its heel or toe moves slower than this
# (horizontally); in swing the foot moves at 2-4 m/s.
FOOT_ON_GROUND_MPS: float = 0.8
# Walking speed: the pelvis' forward velocity, low-passed at this cutoff (below the stride rate).
SPEED_CUTOFF_HZ: float = 0.5
# Foot-flat (for levelling the foot): this fraction of stance samples with the lowest foot angular speed.
FOOT_FLAT_FRACTION: float = 0.2
MM_PER_M: float = 1000.0
# Length units of POINT:UNITS (and of the plate geometry ezc3d reports in them), in mm.
LENGTH_UNITS_MM: dict[str, float] = {"mm": 1.0, "cm": 10.0, "dm": 100.0, "m": 1000.0}
# POINT groups that list the labels which are not positions (PiG's angles, forces, moments, …):
# those are not scaled by POINT:UNITS. Files without the lists fall back to the label's ending.
NON_POSITION_GROUPS: tuple[str, ...] = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
NON_POSITION_ENDING = re.compile(r"(Angles?|Force|GRF|Moment|Power)$")
# POINT:MOMENT_UNITS (spaces, dots and '·' dropped, lower case) → N·m. PiG writes its moments
# normalised by body mass (N·mm/kg) under the unit "Nmm"; a "/kg" ending says so explicitly.
MOMENT_UNITS_NM: dict[str, float] = {"nmm": 1e-3, "ncm": 1e-2, "nm": 1.0}
DEFAULT_MOMENT_UNIT: str = "Nmm"
# A walking ankle moment peaks at 1-2 N·m/kg (running: up to about 3): a larger normalised peak
# means the moment is not normalised by mass, or its unit is wrong.
MAX_ANKLE_MOMENT_NM_PER_KG: float = 4.0
# Gait-event labels (lower case) that start and end stance; Nexus writes "Foot Strike"/"Foot Off".
STRIKE_LABELS: frozenset[str] = frozenset({"foot strike", "heel strike", "foot contact", "initial contact"})
OFF_LABELS: frozenset[str] = frozenset({"foot off", "toe off"})
# Where subject data may be, in this order: groups, then parameter names (lower case, without
# spaces or underscores; a "<subject>:" prefix is allowed).
SUBJECT_GROUPS: tuple[str, ...] = ("PROCESSING", "SUBJECTS", "SUBJECT")
MASS_PARAMETERS: tuple[str, ...] = ("bodymass", "mass", "weight")
HEIGHT_PARAMETERS: tuple[str, ...] = ("height", "bodyheight")
# Force-platform types ezc3d turns into forces (1: Fx Fy Fz COP Tz, 2: F M, 3: Kistler 8 channels,
# 4: F M through the calibration matrix).
PLATE_TYPES: tuple[int, ...] = (1, 2, 3, 4)


# ezc3d's parameters: group → name → {"value": …}, untyped nested dicts.
C3dParameters = Mapping[str, Any]


@dataclass(frozen=True)
class ForcePlate:
    """One plate, in the lab frame: corners (4, 3) mm and the vertical force (N) at the point rate."""

    corners_mm: np.ndarray
    vertical_force_n: np.ndarray


@dataclass(frozen=True)
class C3dRecording:
    """What the importer needs from one PiG c3d file, at the point rate, in lab coordinates (mm).

    ``moment_to_nm`` turns the PiG moments (in ``moment_unit``) into N·m, or N·m/kg; ``moment_per_kg``
    is True where the unit says "/kg", None where it does not say (PiG normalises anyway).
    """

    path: Path
    rate_hz: float
    first_frame: int
    points: dict[str, np.ndarray]  # label → (n, 3), NaN where the marker was not reconstructed
    events: dict[str, list[tuple[int, str]]]  # side → [(sample index, "Foot Strike"|"Foot Off"), …]
    plates: list[ForcePlate]
    body_mass_kg: float | None
    height_m: float | None
    moment_unit: str = DEFAULT_MOMENT_UNIT
    moment_to_nm: float = 1.0 / MM_PER_M
    moment_per_kg: bool | None = None
    subject: str | None = None
    notes: tuple[str, ...] = ()

    @property
    def n_samples(self) -> int:
        return next(iter(self.points.values())).shape[0]


def _parameter(parameters: C3dParameters, group: str, name: str) -> Any:
    try:
        return parameters[group][name]["value"]
    except (KeyError, TypeError):
        return None


def _positive_scalar(value: object | None, index: int = 0) -> float | None:
    try:
        number = float(np.asarray(value, dtype=np.float64).ravel()[index])
    except (TypeError, ValueError, IndexError):
        return None
    return number if math.isfinite(number) and number > 0 else None


def _strings(value: object | None) -> list[str]:
    return [str(v).strip() for v in (value if isinstance(value, list | tuple) else [])]


def read_c3d(path: str | Path, subject: str | None = None) -> C3dRecording:
    """Read points, gait events, force plates and subject data of a c3d file with ezc3d.

    Labels lose their subject prefix (``Subject01:LFEO`` → ``LFEO``); with several subjects in
    the file, ``subject`` picks one. Positions come out in mm whatever ``POINT:UNITS`` says.
    """
    path = Path(path)
    c3d = _open_c3d(path)
    parameters = c3d["parameters"]
    rate_hz = _positive_scalar(_parameter(parameters, "POINT", "RATE"))
    if rate_hz is None:
        raise ImportFormatError(f"{path}: POINT:RATE is missing or not positive")
    labels = _strings(_parameter(parameters, "POINT", "LABELS"))
    for extra in ("LABELS2", "LABELS3"):
        labels += _strings(_parameter(parameters, "POINT", extra))
    data = c3d["data"]["points"]
    n = data.shape[2]
    if n < 2:
        raise ImportFormatError(f"{path}: holds {n} point frame(s); a trial needs at least 2")
    notes: list[str] = []
    prefix = _subject_prefix(labels, parameters, subject, path)
    if prefix:
        notes.append(f"labels of subject {prefix[:-1]!r} (prefix {prefix!r} removed)")
    name = prefix[:-1] if prefix else _single_subject_name(parameters)
    to_mm = _point_length_mm(parameters, path)
    if to_mm != 1.0:
        notes.append(f"positions in {_unit(parameters, 'POINT', 'UNITS')} (POINT:UNITS), converted to mm")
    non_positions = _non_position_labels(parameters, prefix)
    residuals = c3d["data"]["meta_points"]["residuals"][0]
    points: dict[str, np.ndarray] = {}
    for i, label in enumerate(labels[: data.shape[1]]):
        if ":" in label and not label.startswith(prefix or "\0"):
            continue  # another subject's point
        own = label[len(prefix) :] if prefix and label.startswith(prefix) else label
        if own in points and not label.startswith(prefix or "\0"):
            continue  # an unprefixed point does not replace the subject's
        xyz = data[:3, i, :].T.astype(np.float64)
        xyz[residuals[i] < 0] = np.nan
        is_position = own not in non_positions and not NON_POSITION_ENDING.search(own)
        points[own] = xyz * to_mm if is_position and to_mm != 1.0 else xyz
    first_frame = int(c3d["header"]["points"]["first_frame"])
    events = _read_events(parameters, rate_hz, first_frame, path, name if prefix else None)
    plates, plate_notes = _read_plates(c3d, parameters, rate_hz, n, path)
    moment_unit, moment_to_nm, per_kg, moment_notes = _moment_unit(parameters, path)
    mass, mass_source = _subject_value(parameters, MASS_PARAMETERS, name)
    height, height_source = _subject_value(parameters, HEIGHT_PARAMETERS, name)
    for source in (mass_source, height_source):
        if source and source != "PROCESSING:Bodymass" and source != "PROCESSING:Height":
            notes.append(f"subject data from {source}")
    return C3dRecording(
        path,
        rate_hz,
        first_frame,
        points,
        events,
        plates,
        mass,
        None if height is None else height_to_m(height),
        moment_unit,
        moment_to_nm,
        per_kg,
        name,
        (*notes, *plate_notes, *moment_notes),
    )


def _open_c3d(path: Path) -> ezc3d.c3d:
    """The ezc3d file with its force-platform data; a plate type ezc3d cannot read is named."""
    try:
        return ezc3d.c3d(str(path), extract_forceplat_data=True)
    except Exception as exc:  # ezc3d raises plain RuntimeError/IOError with its own text
        try:
            bare = ezc3d.c3d(str(path))
        except Exception:
            raise ImportFormatError(f"{path}: not a readable c3d file: {exc}") from exc
        types = _parameter(bare["parameters"], "FORCE_PLATFORM", "TYPE")
        types = np.asarray([] if types is None else types, dtype=int).ravel()
        unsupported = sorted({int(t) for t in types} - set(PLATE_TYPES))
        what = f"type(s) {', '.join(map(str, unsupported))}" if unsupported else f"types {types.tolist()}"
        raise ImportFormatError(
            f"{path}: the force plates cannot be read (FORCE_PLATFORM:TYPE {what}; ezc3d reads types "
            f"{', '.join(map(str, PLATE_TYPES))}): {exc}"
        ) from exc


def _single_subject_name(parameters: C3dParameters) -> str | None:
    names = [n for n in _strings(_parameter(parameters, "SUBJECTS", "NAMES")) if n]
    return names[0] if len(names) == 1 else None


def _subject_prefix(labels: Sequence[str], parameters: C3dParameters, subject: str | None, path: Path) -> str:
    """The label prefix (``Name:``) of the subject to import; '' where the labels carry none."""
    prefixes = sorted({label.split(":", 1)[0] for label in labels if ":" in label})
    names = [n for n in _strings(_parameter(parameters, "SUBJECTS", "NAMES")) if n]
    if subject is not None:
        if subject in prefixes:
            return f"{subject}:"
        if not prefixes and (not names or subject in names):
            return ""
        raise ImportFormatError(
            f"{path}: no subject {subject!r}; the file has {', '.join(prefixes or names) or 'no subject names'}"
        )
    if len(prefixes) > 1:
        raise ImportFormatError(
            f"{path}: the labels belong to {len(prefixes)} subjects ({', '.join(prefixes)}); choose one "
            "with --subject NAME (or a 'subject' column in --subjects)"
        )
    return f"{prefixes[0]}:" if prefixes else ""


def _unit(parameters: C3dParameters, group: str, name: str) -> str | None:
    units = _strings(_parameter(parameters, group, name))
    return units[0] if units and units[0] else None


def _point_length_mm(parameters: C3dParameters, path: Path) -> float:
    """mm per unit of POINT:UNITS (absent: mm, the c3d default)."""
    unit = _unit(parameters, "POINT", "UNITS") or "mm"
    if unit.lower() not in LENGTH_UNITS_MM:
        raise ImportFormatError(
            f"{path}: POINT:UNITS {unit!r} is not a length unit this importer knows ({', '.join(LENGTH_UNITS_MM)})"
        )
    return LENGTH_UNITS_MM[unit.lower()]


def _non_position_labels(parameters: C3dParameters, prefix: str) -> set[str]:
    """Labels (prefix removed) that POINT's type groups list as angles, forces, moments, …"""
    groups = set(NON_POSITION_GROUPS) | {g.upper() for g in _strings(_parameter(parameters, "POINT", "TYPE_GROUPS"))}
    labels = {label for group in groups for label in _strings(_parameter(parameters, "POINT", group))}
    return {label[len(prefix) :] if prefix and label.startswith(prefix) else label for label in labels}


def _moment_unit(parameters: C3dParameters, path: Path) -> tuple[str, float, bool | None, list[str]]:
    """POINT:MOMENT_UNITS, N·m per that unit, whether it says "/kg", and a note where it is assumed."""
    unit = _unit(parameters, "POINT", "MOMENT_UNITS")
    notes = [] if unit else [f"POINT:MOMENT_UNITS is absent: moments taken in {DEFAULT_MOMENT_UNIT} (PiG's unit)"]
    key = re.sub(r"[\s.·*]", "", unit or DEFAULT_MOMENT_UNIT).lower()
    per_kg = key.endswith("/kg") or None
    key = key.removesuffix("/kg")
    if key not in MOMENT_UNITS_NM:
        raise ImportFormatError(
            f"{path}: POINT:MOMENT_UNITS {unit!r} is not a moment unit this importer knows (Nmm, Ncm, Nm, with or without /kg)"
        )
    return unit or DEFAULT_MOMENT_UNIT, MOMENT_UNITS_NM[key], per_kg, notes


def _subject_value(
    parameters: C3dParameters, names: Sequence[str], subject: str | None
) -> tuple[float | None, str | None]:
    """The first positive value of a subject parameter (``names``, in ``SUBJECT_GROUPS``), and where it was.

    A ``<subject>:`` prefixed name counts for that subject only; a list (one value per subject,
    e.g. in ``SUBJECTS``) gives the subject's entry by ``SUBJECTS:NAMES``.
    """
    subject_names = [n for n in _strings(_parameter(parameters, "SUBJECTS", "NAMES")) if n]
    index = subject_names.index(subject) if subject in subject_names else 0
    for group in SUBJECT_GROUPS:
        entries = parameters.get(group) or {}
        for wanted in names:
            for key in entries:
                owner, _, base = key.rpartition(":")
                if owner and owner != subject:
                    continue
                if re.sub(r"[\s_]", "", base).lower() != wanted:
                    continue
                value = entries[key].get("value") if isinstance(entries[key], Mapping) else None
                size = np.asarray(value).size if isinstance(value, np.ndarray | list) else 0
                number = _positive_scalar(value, index if size == len(subject_names) > 1 else 0)
                if number is not None:
                    return number, f"{group}:{key}"
    return None, None


def height_to_m(height: float) -> float:
    """A subject height in m from mm (PiG), cm or m, told apart by size."""
    if height > 300.0:
        return height / MM_PER_M
    return height / 100.0 if height > 3.0 else height


def _read_events(
    parameters: C3dParameters, rate_hz: float, first_frame: int, path: Path, subject: str | None = None
) -> dict[str, list[tuple[int, str]]]:
    """EVENT:TIMES (row 1: seconds from the capture's frame 0) per context, as sample indices.

    Contexts and labels match in any case; "Heel Strike"/"Foot Contact" count as Foot Strike and
    "Toe Off" as Foot Off. Where EVENT:SUBJECTS names several subjects, ``subject``'s are kept.
    """
    labels = _strings(_parameter(parameters, "EVENT", "LABELS"))
    contexts = _strings(_parameter(parameters, "EVENT", "CONTEXTS"))
    times = _parameter(parameters, "EVENT", "TIMES")
    out: dict[str, list[tuple[int, str]]] = {side: [] for side in SIDES}
    if not labels or times is None:
        return out
    seconds = np.asarray(times, dtype=np.float64)
    seconds = seconds[1] + 60.0 * seconds[0] if seconds.ndim == 2 else seconds.ravel()
    if len(contexts) != len(labels) or seconds.size < len(labels):
        raise ImportFormatError(f"{path}: EVENT:LABELS, CONTEXTS and TIMES have different lengths")
    owners = _strings(_parameter(parameters, "EVENT", "SUBJECTS"))
    several = len({o for o in owners if o}) > 1 and len(owners) == len(labels)
    if several and subject not in owners:
        raise ImportFormatError(
            f"{path}: the events belong to subjects {', '.join(sorted(set(owners)))}; choose one with --subject NAME (or a 'subject' column in --subjects)"
        )
    # EVENT:TIMES may hold more (unused) slots than there are labels.
    for k, (label, context, t_s) in enumerate(zip(labels, contexts, seconds[: len(labels)], strict=True)):
        if several and owners[k] not in (subject, ""):
            continue
        side = next((s for s, c in EVENT_CONTEXT.items() if c.lower() == context.lower()), None)
        kind = "Foot Strike" if label.lower() in STRIKE_LABELS else "Foot Off" if label.lower() in OFF_LABELS else None
        if side is None or kind is None:
            continue
        out[side].append((round(t_s * rate_hz) - first_frame, kind))
    for side in SIDES:
        out[side].sort()
    return out


def _read_plates(
    c3d: Mapping, parameters: C3dParameters, rate_hz: float, n: int, path: Path
) -> tuple[list[ForcePlate], list[str]]:
    """ezc3d's force-platform data (global frame), the vertical force anti-aliased to the point rate."""
    used = _positive_scalar(_parameter(parameters, "FORCE_PLATFORM", "USED"))
    platforms = c3d["data"].get("platform", [])
    if not used or not platforms:
        return [], []
    analog_rate_hz = _positive_scalar(_parameter(parameters, "ANALOG", "RATE"))
    if analog_rate_hz is None:
        raise ImportFormatError(f"{path}: ANALOG:RATE is missing; the force plates cannot be timed")
    grid = np.arange(n) / rate_hz
    plates, notes = [], []
    for k, platform in enumerate(platforms):
        force = np.asarray(platform["force"], dtype=np.float64)
        unit = str(platform.get("unit_force", "N")).strip()
        if unit not in ("N", ""):
            raise ImportFormatError(f"{path}: force plate {k + 1} unit {unit!r}; expected N")
        fz = np.nan_to_num(force[2])
        t = np.arange(fz.size) / analog_rate_hz
        if fz.size < 2 or t[-1] < grid[-1] - 1.0 / analog_rate_hz:
            raise ImportFormatError(f"{path}: force plate data is shorter than the marker data")
        if math.isclose(analog_rate_hz, rate_hz):
            vertical = fz[:n]
        else:
            vertical = resample_block(t, fz[:, None], grid, rate_hz)[:, 0]
        # A plate whose z axis points down gives the load on the plate, not the reaction on the foot.
        if vertical.min() < -channels.STANCE_GRF_THRESHOLD_N and -vertical.min() > vertical.max():
            vertical = -vertical
            notes.append(f"force plate {k + 1}: vertical force negative (load on the plate); sign flipped")
        if not (vertical > channels.STANCE_GRF_THRESHOLD_N).any():
            notes.append(f"force plate {k + 1}: no load in the trial")
        position_unit = str(platform.get("unit_position", "mm")).strip() or "mm"
        if position_unit.lower() not in LENGTH_UNITS_MM:
            raise ImportFormatError(f"{path}: force plate {k + 1} positions in {position_unit!r}; not a length unit")
        corners = np.asarray(platform["corners"], dtype=np.float64).T
        plates.append(ForcePlate(corners * LENGTH_UNITS_MM[position_unit.lower()], vertical))
    return plates, notes


# --- gaps ------------------------------------------------------------------------------------------


def fill_short_gaps(values: np.ndarray, max_gap: int) -> np.ndarray:
    """Cubic-spline fill of interior NaN runs of at most ``max_gap`` samples in (n,) or (n, k) data."""
    values = np.array(values, dtype=np.float64)
    flat = values.reshape(values.shape[0], -1)
    missing = ~np.isfinite(flat).all(axis=1)
    present = np.flatnonzero(~missing)
    if present.size < 4 or not missing.any():
        return values
    spline = CubicSpline(present, flat[present], axis=0)
    for start, stop in valid_runs(missing):
        if start > 0 and stop < len(missing) and stop - start <= max_gap:
            flat[start:stop] = spline(np.arange(start, stop))
    return flat.reshape(values.shape)


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    runs = valid_runs(mask)
    return max(runs, key=lambda r: r[1] - r[0]) if runs else (0, 0)


# --- geometry --------------------------------------------------------------------------------------


def walking_frame(pelvis_mm: np.ndarray, mirror: bool, source: str) -> np.ndarray:
    """3×3 map from lab to trial coordinates: x = the pelvis' mean walking direction, y left, z up.

    ``mirror`` also reflects the lateral axis (y → −y), which turns a right leg into a left one.
    """
    present = np.flatnonzero(np.isfinite(pelvis_mm).all(axis=1))
    if present.size < 2:
        raise ImportFormatError(f"{source}: the pelvis markers ({', '.join(PELVIS_MARKERS)}) are missing")
    travel = pelvis_mm[present[-1], :2] - pelvis_mm[present[0], :2]
    if np.hypot(*travel) < MIN_WALK_DISTANCE_MM:
        raise ImportFormatError(
            f"{source}: the pelvis moves {np.hypot(*travel):.0f} mm; an overground walking trial "
            f"needs at least {MIN_WALK_DISTANCE_MM:.0f} mm"
        )
    heading = math.atan2(travel[1], travel[0])
    lab_to_walk = Rotation.from_euler("z", -heading).as_matrix()
    return np.diag([1.0, -1.0, 1.0]) @ lab_to_walk if mirror else lab_to_walk


def _inside_plate(points_xy: np.ndarray, corners_xy: np.ndarray, margin_mm: float) -> np.ndarray:
    """Which (n, 2) points lie within a (rectangular) plate grown by ``margin_mm``; NaN points do not."""
    centre = corners_xy.mean(axis=0)
    u = corners_xy[1] - corners_xy[0]
    v = corners_xy[3] - corners_xy[0]
    half_u, half_v = np.linalg.norm(u) / 2, np.linalg.norm(v) / 2
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    rel = points_xy - centre
    with np.errstate(invalid="ignore"):
        return (np.abs(rel @ u) <= half_u + margin_mm) & (np.abs(rel @ v) <= half_v + margin_mm)


@dataclass(frozen=True)
class FootContacts:
    """Per sample: which plates a foot touches, and whether it stands entirely inside each."""

    touches: np.ndarray  # (n_plates, n) bool
    entirely_on: np.ndarray  # (n_plates, n) bool


def foot_contacts(
    markers_mm: Sequence[np.ndarray], toe_tip_mm: np.ndarray | None, plates: Sequence[ForcePlate], loaded: np.ndarray
) -> FootContacts:
    """Foot markers and the estimated toe tip (each (n, 3), trial frame) against the loaded plates.

    A foot touches a plate when any of its points lies within ``TOUCH_MARGIN_MM`` of it, and stands
    entirely on it when all its markers (heel, toe, ankle: not the estimated toe tip, which the lab's
    own plate assignment also ignores) lie inside it.
    """
    touches = np.zeros(loaded.shape, dtype=bool)
    entire = np.zeros(loaded.shape, dtype=bool)
    for k, plate in enumerate(plates):
        corners = plate.corners_mm[:, :2]
        inside_any = np.zeros(loaded.shape[1], dtype=bool)
        inside_all = np.ones(loaded.shape[1], dtype=bool)
        for point in markers_mm:
            inside_any |= _inside_plate(point[:, :2], corners, TOUCH_MARGIN_MM)
            inside_all &= _inside_plate(point[:, :2], corners, 0.0)
        if toe_tip_mm is not None:
            inside_any |= _inside_plate(toe_tip_mm[:, :2], corners, TOUCH_MARGIN_MM)
        touches[k] = loaded[k] & inside_any
        entire[k] = loaded[k] & inside_all
    return FootContacts(touches, entire)


# --- stance ----------------------------------------------------------------------------------------


def stance_from_events(events: Sequence[tuple[int, str]], n: int, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Stance flag (1 from Foot Strike to Foot Off) and where it is known (between the first and last event).

    Events outside ``[0, n)`` (before or after a cropped trial) still set the state they start.
    Before the first event the leg is taken in the state that event ends, after the last in the
    state it starts; those samples are marked unknown.
    """
    stance = np.zeros(n)
    known = np.zeros(n, dtype=bool)
    for (i, a), (j, b) in pairwise(events):
        if a == b:
            raise ImportFormatError(
                f"{source}: two '{a}' events in a row (samples {i} and {j}); the events must alternate"
            )
    if not events:
        return stance, known
    first, last = events[0], events[-1]

    def at(i: int) -> int:
        return min(max(i, 0), n)

    stance[: at(first[0])] = 1.0 if first[1] == "Foot Off" else 0.0
    for (i, label), (j, _) in pairwise(events):
        stance[at(i) : at(j)] = 1.0 if label == "Foot Strike" else 0.0
    stance[at(last[0]) :] = 1.0 if last[1] == "Foot Strike" else 0.0
    known[at(first[0]) : at(last[0] + 1)] = True
    return stance, known


def events_in_trial(events: Sequence[tuple[int, str]], n: int) -> list[tuple[int, str]]:
    """A leg's events if at least one lies in ``[0, n)``; none otherwise (stance then comes from the plates)."""
    return list(events) if any(0 <= i < n for i, _ in events) else []


def _dilate(mask: np.ndarray, samples: int) -> np.ndarray:
    if samples <= 0 or not mask.any():
        return mask
    return np.convolve(mask.astype(np.float64), np.ones(2 * samples + 1), mode="same") > 0.5


# --- one leg ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SubjectData:
    """Who walked: body mass and height, the mass PiG normalised its moments by (if known), and the
    factor that turns the file's moments into N·m/kg of this body mass."""

    body_mass_kg: float
    height_m: float
    pig_mass_kg: float
    moment_to_nm_per_kg: float


@dataclass
class LegTrial:
    """One imported leg before writing: the trial frame and what the import found."""

    frame: pd.DataFrame
    comfortable_speed_mps: float
    notes: list[str] = field(default_factory=list)


def _points(rec: C3dRecording, labels: Sequence[str], source: str) -> list[np.ndarray]:
    missing = [label for label in labels if label not in rec.points]
    if missing:
        raise ImportFormatError(
            f"{source}: no Plug-in Gait output(s) {', '.join(missing)}; run the PiG model (with kinetics) in Nexus first"
        )
    return [rec.points[label] for label in labels]


def required_labels(side: Side) -> list[str]:
    """The PiG points a leg's trial cannot do without: segment frames and the ankle moment."""
    p = SIDE_PREFIX[side]
    return [f"{p}{seg}{a}" for seg in PIG_SEGMENTS.values() for a in AXIS_POINTS] + [f"{p}AnkleMoment"]


def pelvis_centre_mm(rec: C3dRecording) -> np.ndarray:
    """Mean of the pelvis markers present per sample (``PELO`` if there are none)."""
    markers = [rec.points[m] for m in PELVIS_MARKERS if m in rec.points]
    if not markers and "PELO" in rec.points:
        markers = [rec.points["PELO"]]
    if not markers:
        raise ImportFormatError(
            f"{rec.path}: no pelvis markers ({', '.join(PELVIS_MARKERS)} or PELO) for the walking direction"
        )
    stacked = np.stack(markers)
    counts = np.isfinite(stacked[..., 0]).sum(axis=0)
    with np.errstate(invalid="ignore"):
        centre = np.nansum(np.nan_to_num(stacked, nan=0.0), axis=0) / counts[:, None]
    centre[counts == 0] = np.nan
    return centre


def pig_normalising_mass_kg(rec: C3dRecording) -> float | None:
    """The mass PiG divided by: ``PROCESSING:Bodymass``, else plate force ÷ PiG's normalised GRF (N/kg).

    PiG's ``{L,R}GroundReactionForce`` is the assigned plate's force over the mass it normalises by,
    so on the plate that carries it (loaded in most of its samples) the ratio is that mass.
    """
    if rec.body_mass_kg is not None:
        return rec.body_mass_kg
    masses = []
    for side in SIDES:
        grf = rec.points.get(f"{SIDE_PREFIX[side]}GroundReactionForce")
        if grf is None:
            continue
        ok = np.isfinite(grf[:, 2]) & (grf[:, 2] > 1.0)
        for plate in rec.plates:
            loaded = plate.vertical_force_n[ok] > channels.STANCE_GRF_THRESHOLD_N
            if ok.sum() >= 10 and loaded.mean() > 0.5:
                masses.append(float(np.median(plate.vertical_force_n[ok][loaded] / grf[ok, 2][loaded])))
    # A ratio near 1 kg means PiG's GRF is in N, not normalised: it tells no mass.
    masses = [m for m in masses if BODY_MASS_RANGE_KG[0] <= m <= BODY_MASS_RANGE_KG[1]]
    return float(np.median(masses)) if masses else None


def plate_body_weight_kg(rec: C3dRecording) -> float | None:
    """Body mass the plates imply: the largest mean vertical force over the middle of a plate contact
    (single support, where the vertical GRF averages body weight), over g."""
    means = []
    for plate in rec.plates:
        for start, stop in valid_runs(plate.vertical_force_n > channels.STANCE_GRF_THRESHOLD_N):
            if stop - start >= 20:
                cut = (stop - start) // 5
                means.append(float(plate.vertical_force_n[start + cut : stop - cut].mean()))
    return max(means) / G_MPS2 if means else None


def import_leg(rec: C3dRecording, side: Side, subject: SubjectData, cohort: str, *, encoder: bool = True) -> LegTrial:
    """The trial frame of one leg (right legs mirrored into left-leg conventions).

    ``encoder=False`` leaves ``encoder_angle_deg`` empty, so preprocessing uses the foot-pitch proxy
    as for any trial recorded without an exo.
    """
    source = f"{rec.path} ({side} leg)"
    if not rec.plates:
        raise ImportFormatError(
            f"{rec.path}: no force plates (FORCE_PLATFORM:USED is 0); stance and gt_valid need them"
        )
    p = SIDE_PREFIX[side]
    labels = required_labels(side)
    *segment_points, moment_points = _points(rec, labels, source)
    rate = rec.rate_hz
    max_gap = round(MAX_FILLED_GAP_S * rate)
    frames = [fill_short_gaps(x, max_gap) for x in segment_points]
    moment = fill_short_gaps(moment_points[:, 0], max_gap)
    notes: list[str] = []

    # Trim to the longest stretch where every segment point is present after filling short gaps.
    complete = np.all([np.isfinite(x).all(axis=1) for x in frames], axis=0)
    start, stop = _longest_run(complete)
    if (stop - start) < MIN_TRIAL_S * rec.rate_hz:
        worst = max(
            labels[:-1],
            key=lambda lab: int((~np.isfinite(fill_short_gaps(rec.points[lab], max_gap)).all(axis=1)).sum()),
        )
        raise ImportFormatError(
            f"{source}: gaps: the segment points are complete for only {(stop - start) / rec.rate_hz:.2f} s "
            f"(at least {MIN_TRIAL_S:g} s needed; {worst} is missing longest, beyond the "
            f"{MAX_FILLED_GAP_S:g} s gaps that are filled)"
        )
    if (start, stop) != (0, rec.n_samples):
        notes.append(
            f"{side}: kept samples {start}-{stop - 1} of {rec.n_samples}: the segment points have longer gaps outside"
        )
    n = stop - start
    crop = slice(start, stop)

    mirror = side == "right"
    pelvis = pelvis_centre_mm(rec)
    to_walk = walking_frame(pelvis[crop], mirror, source)
    lateral_sign = -1.0 if mirror else 1.0

    def walk(points_mm: np.ndarray) -> np.ndarray:
        return points_mm[crop] @ to_walk.T

    # Stance and ground-truth validity.
    events = events_in_trial([(i - start, label) for i, label in rec.events[side]], n)
    plates = [ForcePlate(plate.corners_mm @ to_walk.T, plate.vertical_force_n[crop]) for plate in rec.plates]
    loaded = np.array([plate.vertical_force_n > channels.STANCE_GRF_THRESHOLD_N for plate in plates])
    other = SIDES[1 - SIDES.index(side)]

    def contacts_of(s: Side) -> FootContacts:
        q = SIDE_PREFIX[s]
        markers = [walk(rec.points[f"{q}{m}"]) for m in FOOTPRINT_MARKERS if f"{q}{m}" in rec.points]
        if not markers:  # no foot markers exported: the PiG toe and ankle centres
            markers = [walk(rec.points[f"{q}{lab}"]) for lab in ("FOO", "TIO") if f"{q}{lab}" in rec.points]
        if not markers:
            return FootContacts(np.zeros_like(loaded), np.zeros_like(loaded))
        toe_tip = None
        if f"{q}HEE" in rec.points and f"{q}TOE" in rec.points:
            heel, toe = walk(rec.points[f"{q}HEE"]), walk(rec.points[f"{q}TOE"])
            direction = toe - heel
            direction[:, 2] = 0.0
            with np.errstate(invalid="ignore", divide="ignore"):
                toe_tip = toe + TOE_TIP_MM * direction / np.linalg.norm(direction, axis=1, keepdims=True)
        return foot_contacts(markers, toe_tip, plates, loaded)

    def on_ground(s: Side) -> np.ndarray:
        """Where a foot may bear weight: stance by its events, else where its heel or toe is slow."""
        side_events = events_in_trial([(i - start, label) for i, label in rec.events[s]], n)
        if side_events:
            return stance_from_events(side_events, n, source)[0] > 0
        q = SIDE_PREFIX[s]
        markers = [fill_gaps_everywhere(rec.points[f"{q}{m}"]) for m in ("HEE", "TOE") if f"{q}{m}" in rec.points]
        if not markers:
            return np.ones(n, dtype=bool)
        speeds = [
            np.linalg.norm(np.gradient(virtual_imu.lowpass_markers(walk(m), rate), 1.0 / rate, axis=0)[:, :2], axis=1)
            for m in markers
        ]
        return np.min(speeds, axis=0) / MM_PER_M < FOOT_ON_GROUND_MPS

    contacts = contacts_of(side)
    if events:
        stance, known = stance_from_events(events, n, source)
    else:
        notes.append(
            f"{side}: no gait events{' in the trial' if rec.events[side] else ''}; stance from the plates (GRF > {channels.STANCE_GRF_THRESHOLD_N:g} N) only"
        )
        known = np.zeros(n, dtype=bool)
    touches = contacts.touches & on_ground(side)
    other_touches = contacts_of(other).touches & on_ground(other)
    alone_on = touches & ~other_touches  # (plates, n): this foot and no other on the plate
    grf = np.where(alone_on, np.array([plate.vertical_force_n for plate in plates]), 0.0).sum(axis=0)
    if not events:
        stance = (grf > channels.STANCE_GRF_THRESHOLD_N).astype(np.float64)
    on_one_plate = (touches.sum(axis=0) == 1) & (alone_on & contacts.entirely_on).any(axis=0)
    pig_grf = rec.points.get(f"{p}GroundReactionForce")
    pig_used_plate = np.isfinite(pig_grf[crop]).all(axis=1) if pig_grf is not None else np.zeros(n, dtype=bool)
    if pig_grf is None:
        notes.append(
            f"{side}: PiG has no {p}GroundReactionForce: no plate was assigned to this foot, stance is not valid"
        )
    moment_cropped = moment[crop]
    moment_gap = _dilate(~np.isfinite(moment_cropped), round(GAP_MARGIN_S * rate))
    valid_stance = (stance > 0) & on_one_plate & pig_used_plate
    gt_valid = ~moment_gap & ((known & (stance == 0)) | valid_stance)

    # Virtual IMUs.
    columns: dict[str, np.ndarray] = {channels.TIME: np.arange(n) / rate}
    for segment, code in PIG_SEGMENTS.items():
        origin, ant, lat, prox = (
            virtual_imu.lowpass_markers(walk(frames[labels.index(f"{p}{code}{a}")]), rate) for a in AXIS_POINTS
        )
        ant_axis, lat_axis, prox_axis = ant - origin, lateral_sign * (lat - origin), prox - origin
        if segment == "foot":  # PiG foot: P toe → ankle (posterior), A up out of the dorsum
            rotation = virtual_imu.frame_from_axes(-prox_axis, lat_axis, ant_axis)
            rotation, roll_deg, pitch_deg = _level_foot(rotation, stance, rate)
            notes.append(f"{side}: foot levelled at foot-flat by {roll_deg:+.1f} deg roll, {pitch_deg:+.1f} deg pitch")
        else:
            rotation = virtual_imu.frame_from_axes(ant_axis, lat_axis, prox_axis)
        signals = virtual_imu.imu_signals(
            virtual_imu.SegmentFrame(rotation, origin + SENSOR_FRACTION_ALONG_P * prox_axis), rate
        )
        if cohort == "unimpaired":
            signals = virtual_imu.to_unimpaired_mounting(signals)
        columns.update(virtual_imu.imu_columns(segment, signals))

    speed = _walking_speed_mps(walk(fill_gaps_everywhere(pelvis)), rate)
    ankle_angles = rec.points.get(f"{p}AnkleAngles") if encoder else None
    if not encoder:
        encoder_deg = np.full(n, np.nan)
    elif ankle_angles is None:
        notes.append(f"{side}: no {p}AnkleAngles; encoder_angle_deg left empty")
        encoder_deg = np.full(n, np.nan)
    else:
        encoder_deg = fill_short_gaps(ankle_angles[:, 0], max_gap)[crop]
    if not np.isfinite(moment_cropped).any():
        raise ImportFormatError(f"{source}: {p}AnkleMoment is empty throughout; the trial has no ground truth")
    moment_nm_per_kg = fill_gaps_everywhere(moment_cropped) * subject.moment_to_nm_per_kg
    columns.update(
        {
            channels.SPEED: speed,
            channels.ENCODER: encoder_deg,
            channels.MOMENT: moment_nm_per_kg,
            channels.GRF: grf,
            channels.STANCE: stance.astype(np.float64),
            channels.ASSIST: np.zeros(n),
            channels.GT_VALID: gt_valid.astype(np.float64),
        }
    )
    frame = pd.DataFrame({c: columns[c] for c in (*channels.TRIAL_COLUMNS, channels.GT_VALID)})
    if not math.isclose(rate, channels.SAMPLE_RATE_HZ, rel_tol=1e-6):
        frame = to_trial_rate(frame, rate)
        notes.append(f"{side}: resampled from {rate:g} Hz to {channels.SAMPLE_RATE_HZ:g} Hz")
    comfortable = float(np.clip(np.median(speed), 0.1, 3.0))
    return LegTrial(frame, comfortable, notes)


def to_trial_rate(frame: pd.DataFrame, rate_hz: float) -> pd.DataFrame:
    """A leg's frame at the capture rate onto the 100 Hz grid: signals by ``preprocess.align_streams``
    (polyphase or anti-aliased spline, angles unwrapped), ``stance`` from the nearest sample,
    ``gt_valid`` as a flag (valid only between two valid capture samples)."""
    flags = [channels.STANCE, channels.GT_VALID]
    signals = align_streams([frame.drop(columns=flags)], channels.SAMPLE_RATE_HZ, stance_from="nearest")
    grid = signals[channels.TIME].to_numpy()
    nearest = np.clip(np.round(grid * rate_hz).astype(int), 0, len(frame) - 1)
    signals[channels.STANCE] = frame[channels.STANCE].to_numpy()[nearest]
    signals[channels.GT_VALID] = gt_valid_on_grid(
        grid, frame[channels.TIME].to_numpy(), frame[channels.GT_VALID].to_numpy()
    )
    signals[channels.TIME] = np.arange(len(signals)) * channels.SAMPLE_PERIOD_S
    return signals[[*channels.TRIAL_COLUMNS, channels.GT_VALID]]


def fill_gaps_everywhere(values: np.ndarray) -> np.ndarray:
    """Linear interpolation over every NaN sample (edges held), column by column."""
    out = np.array(values, dtype=np.float64)
    flat = out.reshape(out.shape[0], -1)
    idx = np.arange(flat.shape[0])
    for k in range(flat.shape[1]):
        ok = np.isfinite(flat[:, k])
        if not ok.any():
            raise ImportFormatError("a required trajectory has no samples at all")
        flat[:, k] = np.interp(idx, idx[ok], flat[ok, k])
    return out


def _level_foot(rotation: Rotation, stance: np.ndarray, rate_hz: float) -> tuple[Rotation, float, float]:
    """Re-mount the foot sensor so that it reads zero roll and pitch at foot-flat; returns the offsets (deg).

    Foot-flat is the quietest part of stance: the ``FOOT_FLAT_FRACTION`` of stance samples with the
    lowest foot angular speed. PiG's foot axis runs from the toe marker to the ankle centre and its
    lateral axis comes from the tibia, not from the sole, so a flat foot would read a tilt. With the
    mean foot-flat orientation ``Rz(ψ) Ry(θ) Rx(φ)``, the fixed mounting ``(Ry(θ) Rx(φ))⁻¹`` is
    applied in the sensor frame, which keeps heading and makes the sole level at foot-flat.
    """
    in_stance = np.flatnonzero(stance > 0)
    if in_stance.size < 10:
        return rotation, 0.0, 0.0
    speed_dps = np.linalg.norm(virtual_imu.body_angular_velocity_dps(rotation, rate_hz)[in_stance], axis=1)
    quiet = in_stance[speed_dps <= np.quantile(speed_dps, FOOT_FLAT_FRACTION)]
    roll_deg, pitch_deg, _ = rotation[quiet].mean().as_euler("xyz", degrees=True)
    tilt = Rotation.from_euler("y", pitch_deg, degrees=True) * Rotation.from_euler("x", roll_deg, degrees=True)
    return rotation * tilt.inv(), float(roll_deg), float(pitch_deg)


def _walking_speed_mps(pelvis_walk_mm: np.ndarray, rate_hz: float) -> np.ndarray:
    """Forward speed of the pelvis centre, low-passed below the stride rate, clipped to 0-3 m/s."""
    forward_m = virtual_imu.lowpass_markers(pelvis_walk_mm[:, 0], rate_hz) / MM_PER_M
    velocity = np.gradient(forward_m, 1.0 / rate_hz)
    sos = butter(2, SPEED_CUTOFF_HZ, fs=rate_hz, output="sos")
    padlen = min(3 * (2 * len(sos) + 1), velocity.size - 1)
    return np.clip(sosfiltfilt(sos, velocity, padlen=padlen), *channels.PHYSICAL_RANGES[channels.SPEED])


# --- subjects and the command ---------------------------------------------------------------------


def read_subjects_csv(path: Path) -> dict[str, dict[str, str]]:
    """A subject table: ``file`` (c3d name, with or without .c3d) and any of ``participant_id``,
    ``body_mass_kg``, ``height_m``, ``subject`` (the file's subject name, where it holds several)."""
    with open(path, encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or "file" not in rows[0]:
        raise ImportFormatError(f"{path}: a subjects CSV needs a header with 'file' and body_mass_kg/height_m")
    allowed = {"file", "participant_id", "body_mass_kg", "height_m", "subject"}
    unknown = sorted(set(rows[0]) - allowed)
    if unknown:
        raise ImportFormatError(
            f"{path}: unknown column(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}"
        )
    table: dict[str, dict[str, str]] = {}
    for i, row in enumerate(rows):
        key = Path(row["file"].strip()).name
        key = key[:-4] if key.lower().endswith(".c3d") else key
        for column in ("body_mass_kg", "height_m"):
            text = (row.get(column) or "").strip()
            if text:
                try:
                    float(text)
                except ValueError:
                    raise ImportFormatError(
                        f"{path}: data row {i + 1}, column {column}: {text!r} is not a number"
                    ) from None
        table[key] = {k: (v or "").strip() for k, v in row.items()}
    return table


def participant_id_from_stem(stem: str) -> str:
    """A valid participant id from a file name: other characters become '-', at most 64 long."""
    pid = re.sub(r"[^A-Za-z0-9_.-]", "-", stem).lstrip("_.-")[:64] or "c3d"
    if not PARTICIPANT_ID_PATTERN.match(pid):
        raise ImportFormatError(f"cannot make a participant id from {stem!r}; give --participant-id")
    return pid


def subject_data(
    rec: C3dRecording, side: Side, body_mass_kg: float | None, height_m: float | None
) -> tuple[SubjectData, list[str]]:
    """Body mass and height (given, else the file's), and the mass PiG normalised by."""
    notes: list[str] = []
    mass = body_mass_kg if body_mass_kg is not None else rec.body_mass_kg
    if mass is None:
        pig_mass, plates_kg = pig_normalising_mass_kg(rec), plate_body_weight_kg(rec)
        hint = (
            f"; PiG's kinetics are normalised by {pig_mass:.1f} kg (plate force / its normalised GRF)"
            if pig_mass
            else f"; the force plates suggest about {plates_kg:.0f} kg"
            if plates_kg
            else ""
        )
        raise ImportFormatError(
            f"{rec.path}: no body mass (no PROCESSING:Bodymass or other mass parameter); give --body-mass-kg "
            f"(or a body_mass_kg column in --subjects){hint}"
        )
    height = height_m if height_m is not None else rec.height_m
    if height is None:
        raise ImportFormatError(
            f"{rec.path}: no height (no PROCESSING:Height or other height parameter); give --height-m (or a height_m column in --subjects)"
        )
    if not BODY_MASS_RANGE_KG[0] <= mass <= BODY_MASS_RANGE_KG[1]:
        raise ImportFormatError(
            f"{rec.path}: body mass {mass:g} kg is outside {BODY_MASS_RANGE_KG[0]:g}-{BODY_MASS_RANGE_KG[1]:g} kg"
        )
    peak_nm = ankle_moment_peak(rec)
    if peak_nm > MAX_ANKLE_MOMENT_NM_PER_KG:
        if rec.moment_per_kg or peak_nm / mass > MAX_ANKLE_MOMENT_NM_PER_KG:
            raise ImportFormatError(
                f"{rec.path}: the PiG ankle moment peaks at {peak_nm:.3g} N·m{'/kg' if rec.moment_per_kg else ''} "
                f"(POINT:MOMENT_UNITS {rec.moment_unit!r}), {peak_nm / mass:.3g} N·m/kg for {mass:g} kg; a walking "
                f"ankle moment peaks at 1-2 N·m/kg, at most {MAX_ANKLE_MOMENT_NM_PER_KG:g}: check the unit"
            )
        notes.append(
            f"moments not normalised by mass (peak {peak_nm:.0f} N·m, PiG's would be under "
            f"{MAX_ANKLE_MOMENT_NM_PER_KG:g} N·m/kg): divided by the body mass {mass:g} kg"
        )
        return SubjectData(mass, height, mass, rec.moment_to_nm / mass), notes
    pig_mass = pig_normalising_mass_kg(rec)
    if pig_mass is None:
        pig_mass = mass
        notes.append("the mass PiG normalised by is unknown; taken as the body mass")
    elif not math.isclose(pig_mass, mass, rel_tol=0.01):
        notes.append(f"PiG normalised by {pig_mass:.1f} kg; moments rescaled to the body mass {mass:g} kg")
    return SubjectData(mass, height, pig_mass, pig_mass / mass * rec.moment_to_nm), notes


def ankle_moment_peak(rec: C3dRecording) -> float:
    """The sagittal PiG ankle moment's 99th percentile of magnitude over both legs, in N·m (or N·m/kg)."""
    values = [rec.points[f"{p}AnkleMoment"][:, 0] for p in SIDE_PREFIX.values() if f"{p}AnkleMoment" in rec.points]
    finite = np.abs(np.concatenate(values)) if values else np.zeros(0)
    finite = finite[np.isfinite(finite)]
    return float(np.percentile(finite, 99)) * rec.moment_to_nm if finite.size else 0.0


def import_c3d(
    path: Path,
    out_dir: Path,
    *,
    sides: Sequence[Side] = ("left",),
    cohort: str = "unimpaired",
    participant_id: str | None = None,
    body_mass_kg: float | None = None,
    height_m: float | None = None,
    subject_name: str | None = None,
    encoder: bool = True,
    compress: bool = False,
) -> list[ImportResult]:
    """Import one c3d file: one trial ``<stem>_<side>`` per leg, one participant (id from the stem).

    ``subject_name`` picks the subject of a file that holds several (labels ``NAME:LFEO``, …).
    """
    if cohort not in channels.COHORTS:
        raise ValueError(f"cohort must be one of {', '.join(channels.COHORTS)}, not {cohort!r}")
    if cohort == "post_stroke" and len(sides) != 1:
        raise ValueError("a post_stroke import needs --side left or right (the paretic leg), not both")
    rec = read_c3d(path, subject_name)
    pid = participant_id or participant_id_from_stem(path.stem)
    legs: list[tuple[Side, LegTrial, list[str]]] = []
    subject: SubjectData | None = None
    for side in sides:
        subject, subject_notes = subject_data(rec, side, body_mass_kg, height_m)
        legs.append((side, import_leg(rec, side, subject, cohort, encoder=encoder), subject_notes))
    assert subject is not None
    speed = float(np.median([leg.comfortable_speed_mps for _, leg, _ in legs]))
    participant = Participant(
        pid, cohort, subject.body_mass_kg, subject.height_m, sides[0] if cohort == "post_stroke" else "none", speed
    )
    results = []
    for k, (side, leg, subject_notes) in enumerate(legs):
        trial_id = f"{participant_id_from_stem(path.stem)}_{side}"
        target = Path(out_dir) / pid / f"{trial_id}.csv{'.gz' if compress else ''}"
        validate_trial(leg.frame, source=f"trial imported from {path} ({side} leg)")
        write_trial(leg.frame, target)
        valid = leg.frame[channels.GT_VALID].to_numpy() == 1.0
        notes = [
            *(rec.notes if k == 0 else ()),
            *subject_notes,
            *leg.notes,
            f"{side}: ground truth valid in {int(valid.sum())} of {len(valid)} samples",
        ]
        results.append(ImportResult(target, participant, len(leg.frame), {str(path): rec.rate_hz}, tuple(notes)))
    upsert_participant(out_dir, participant)
    return results


def import_c3d_source(
    src: Path,
    out_dir: Path,
    *,
    sides: Sequence[Side] = ("left",),
    cohort: str = "unimpaired",
    participant_id: str | None = None,
    body_mass_kg: float | None = None,
    height_m: float | None = None,
    subject_name: str | None = None,
    subjects_csv: Path | None = None,
    encoder: bool = True,
    compress: bool = False,
) -> list[ImportResult]:
    """A c3d file, or every ``*.c3d`` in a folder; ``subjects_csv`` rows override per file."""
    files = sorted(p for p in src.iterdir() if p.suffix.lower() == ".c3d") if src.is_dir() else [src]
    if not files:
        raise ImportFormatError(f"{src}: no .c3d files in the folder")
    if participant_id and len(files) > 1:
        raise ValueError(
            "--participant-id names one participant; with a folder use a participant_id column in --subjects"
        )
    subjects = read_subjects_csv(subjects_csv) if subjects_csv else {}
    results = []
    for path in files:
        row = subjects.get(path.stem, {})
        results += import_c3d(
            path,
            out_dir,
            sides=sides,
            cohort=cohort,
            participant_id=row.get("participant_id") or participant_id,
            body_mass_kg=float(row["body_mass_kg"]) if row.get("body_mass_kg") else body_mass_kg,
            height_m=float(row["height_m"]) if row.get("height_m") else height_m,
            subject_name=row.get("subject") or subject_name,
            encoder=encoder,
            compress=compress,
        )
    return results
