"""`auto`: pick the method for this recording from evidence inside it, never from truth columns, and never leave
the board worse than its current calibration.

Every method that passes its quality gates is scored against the gyro on held-out data (`magcal.fit.judge`); the
best replaces the current calibration (identity for a raw recording) only when clearly better, otherwise the
result is the current calibration, and says so. force=True takes the best candidate anyway. The fitting and the
choice are `magcal.fit.session_fit`'s; this module is the method's own entry point, like the other methods'.
"""

from __future__ import annotations

from magcal.calibration import Calibration
from magcal.fit.common import FitData, FitResult
from magcal.fit.preparation import prepare
from magcal.fit.session_fit import fit_session
from magcal.methods import AUTO
from magcal.threads import single_threaded_blas


@single_threaded_blas()
def fit_from_data(data: FitData, force: bool = False, candidates=None, current: Calibration | None = None,
                  refuse_like_the_method: bool = False, earth_field=None, deviation: bool = True) -> FitResult:
    """The best of `candidates` (default every method) if clearly better than `current` (default identity).

    refuse_like_the_method: one named method, whose own refusal (or forced fit) passes through unchanged.
    earth_field and deviation: as `session_fit.fit_session`.
    """
    method = candidates[0] if refuse_like_the_method else AUTO.name
    return fit_session(data, method, candidates=None if refuse_like_the_method else candidates, force=force,
                       current=current, earth_field=earth_field, deviation=deviation).result()


def fit_auto(rec, attitude=None, force: bool = False, current: Calibration | None = None) -> FitResult:
    """The method whose calibration best agrees with the gyro on held-out data, if clearly better than current."""
    return fit_from_data(prepare(rec, attitude), force, current=current)
