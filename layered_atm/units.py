"""Unit conversions at the user-facing edge.

Inside the simulator everything is SI (m, s, m/s, rad). Users speak knots and
kilometres; field names carry the unit (``speed_kt``, ``length_km``).
"""

from __future__ import annotations

KT_TO_MPS: float = 1852.0 / 3600.0
"""One knot in metres per second."""
MPS_TO_KT: float = 1.0 / KT_TO_MPS
KM_TO_M: float = 1000.0
M_TO_KM: float = 1.0 / KM_TO_M


def kt_to_mps(speed_kt: float) -> float:
    """Knots to metres per second."""
    return speed_kt * KT_TO_MPS


def mps_to_kt(speed_mps: float) -> float:
    """Metres per second to knots."""
    return speed_mps * MPS_TO_KT
