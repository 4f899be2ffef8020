"""Impedance perception (Kikuuwe et al.): online stiffness matrix through a virtual soft finger,
discontinuity detection, and surface normal / stiffness / friction with uncertainty bounds.

Pure numpy/scipy; no gymnasium or pymunk import.
"""

from impenv.estimators.perception.batched import BatchedImpedancePerception, BatchedSurfaceEstimate
from impenv.estimators.perception.batched_surface import search_surfaces
from impenv.estimators.perception.detector import (
    ContactStateMachine,
    DetectedEvent,
    DetectorConfig,
    DiscontinuityDetector,
)
from impenv.estimators.perception.perception import ImpedancePerception
from impenv.estimators.perception.rls import ImpedanceFit, solve_sums
from impenv.estimators.perception.surface import SearchResult, SurfaceEstimate, search_surface

__all__ = [
    "BatchedImpedancePerception",
    "BatchedSurfaceEstimate",
    "ContactStateMachine",
    "DetectedEvent",
    "DetectorConfig",
    "DiscontinuityDetector",
    "ImpedanceFit",
    "ImpedancePerception",
    "SearchResult",
    "SurfaceEstimate",
    "search_surface",
    "search_surfaces",
    "solve_sums",
]
