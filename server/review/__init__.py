"""Review of a recorded session: the peak-error report, the CSV export, ground-truth upload, the
audit trail in sentences, the printed report's context and trends. This module is the package's
public API; the modules behind it are named after what they do."""

from __future__ import annotations

from server.review.audit_sentences import EVENT_ACTIONS, event_text, fold_faults
from server.review.documentation import documentation_rows, session_documentation, sign_off_of
from server.review.errors import ReviewError
from server.review.export import ExportPlan, export_plan, iter_export_csv
from server.review.gain_timeline import GainStep, gain_timeline
from server.review.ground_truth_upload import UploadTooLargeError, add_ground_truth
from server.review.printed_report import clinical_context
from server.review.report import normative, session_report, stride_dict
from server.review.session_measures import session_speed_mps
from server.review.trends import participant_trends, trend_axes

__all__ = [
    "EVENT_ACTIONS",
    "ExportPlan",
    "GainStep",
    "ReviewError",
    "UploadTooLargeError",
    "add_ground_truth",
    "clinical_context",
    "documentation_rows",
    "event_text",
    "export_plan",
    "fold_faults",
    "gain_timeline",
    "iter_export_csv",
    "normative",
    "participant_trends",
    "session_documentation",
    "session_report",
    "session_speed_mps",
    "sign_off_of",
    "stride_dict",
    "trend_axes",
]
