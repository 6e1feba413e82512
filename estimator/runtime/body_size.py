"""Body size and the ankle moment: dynamic similarity (docs/reproduction.md, *Body size*).

Walkers of different size move alike at the same dimensionless speed, and their joint moments per
body mass then grow with their size (Hof 1996, "Scaling gait data to body size"): a 1.1-m child
pushes off with 0.75 Nm/kg where the archive's adults of 1.6-1.8 m push off with 1.15-1.61. Body-worn
sensors barely see a person's size, so a size-scaled model learns the moment of a walker of
``REFERENCE_HEIGHT_M`` (Nm/kg × reference / height) and the engine scales its estimate back by the
participant's height. The normative curves of the simulator are taken as those of that walker.
"""

from __future__ import annotations

import math

# The reference walker. The normative curves (Schwartz et al. 2008) are of typically developing
# children and adolescents; the archive's children, median height 1.47 m, push off with 1.29 Nm/kg
# on the plates, against the curves' 1.23 at free speed.
REFERENCE_HEIGHT_M: float = 1.5
HEIGHT_RANGE_M: tuple[float, float] = (0.5, 2.5)
# Where a participant's height is not recorded: the exo's wearers are adults.
DEFAULT_ADULT_HEIGHT_M: float = 1.70


def checked_height_m(height_m: float, what: str = "height") -> float:
    """``height_m`` if a person can be that tall (``HEIGHT_RANGE_M``), else ValueError naming ``what``."""
    lo, hi = HEIGHT_RANGE_M
    if not (math.isfinite(height_m) and lo <= height_m <= hi):
        raise ValueError(f"{what} must be in [{lo}, {hi}] m, got {height_m}")
    return height_m


def size_factor(height_m: float, reference_height_m: float = REFERENCE_HEIGHT_M) -> float:
    """How much more moment per body mass a walker of ``height_m`` develops than the reference walker."""
    return checked_height_m(height_m) / checked_height_m(reference_height_m, "reference height")
