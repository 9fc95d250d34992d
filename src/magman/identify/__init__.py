"""Identification and verification of the plant and camera from recordings (thesis Sec 3.7).

``identify(logs)`` estimates what a real platform does not tell -- its tilt and
the tilt's direction, the coils' strength against the model, viscous friction
(and rolling resistance when asked), the camera's noise and delay -- from the
project's MCAP recordings or plain position logs, with 95 % intervals, the
keys the logs cannot tell apart, and a verification on held-out windows.  See
docs/identification.md for the method.

Modules: :mod:`~magman.identify.recordings` (what is read),
:mod:`~magman.identify.shooting` (many windows through the compiled plant),
:mod:`~magman.identify.windows`, :mod:`~magman.identify.fit` (the
least-squares problem), :mod:`~magman.identify.estimates`,
:mod:`~magman.identify.verification`, :mod:`~magman.identify.identification`
(the entry point), :mod:`~magman.identify.figures`, :mod:`~magman.identify.files`.
"""

from __future__ import annotations

from magman.identify.files import save_identification
from magman.identify.identification import DEFAULT_KEYS, Identification, identify
from magman.identify.recordings import Recording, RecordingError, read_recording

__all__ = ["DEFAULT_KEYS", "Identification", "Recording", "RecordingError", "identify",
           "read_recording", "save_identification"]

