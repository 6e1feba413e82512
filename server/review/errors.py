"""The one error of a review: the recording or an uploaded file does not allow what was asked."""

from __future__ import annotations


class ReviewError(ValueError):
    """The recording or an uploaded file does not allow the requested review (HTTP 409/422)."""
