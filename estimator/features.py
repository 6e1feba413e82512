"""The 16 raw model inputs of one streaming sample (the run-time counterpart of ``prepare_trial``)."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from estimator import channels

_ENCODER_INDEX = channels.MODEL_CHANNELS.index(channels.ENCODER)


def model_features(values: Mapping[str, float]) -> np.ndarray:
    """``channels.MODEL_CHANNELS`` values of one post-stroke-frame sample as a (16,) float64 array.

    The encoder proxy applies as in :func:`estimator.preprocess.with_encoder_proxy`: a missing or NaN
    ``encoder_angle_deg`` is replaced by the foot's sagittal angle. Standardization is the model's job.
    """
    try:
        features = np.fromiter(
            (
                values.get(name, math.nan) if name == channels.ENCODER else values[name]
                for name in channels.MODEL_CHANNELS
            ),
            dtype=np.float64,
            count=len(channels.MODEL_CHANNELS),
        )
    except KeyError as exc:
        raise KeyError(f"sample lacks model channel {exc.args[0]}") from None
    if math.isnan(features[_ENCODER_INDEX]):
        features[_ENCODER_INDEX] = channels.ENCODER_PROXY_SIGN * values[channels.ENCODER_PROXY]
    return features
