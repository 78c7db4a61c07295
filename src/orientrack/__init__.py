"""orientrack: offline orientation tracking from raw 6-axis IMU logs, and IMU-driven panoramas.

The data flow, one module per step: ``io`` (files in) -> ``calibration`` (physical units) ->
``trajectory`` (orientation estimate) -> ``evaluate`` (scores against ground truth) ->
``panorama`` and ``plots`` (pictures out). Conventions are stated once, in ``conventions``.
"""

from orientrack.errors import OrientrackError

__all__ = ["OrientrackError", "__version__"]
__version__ = "0.1.0"
