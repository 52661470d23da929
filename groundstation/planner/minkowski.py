"""Former home of the exact obstacle growth; it lives in :mod:`ffcommon.minkowski` now.

The mission loader checks fixed points with the same growth as the planner, so the geometry moved to the
package every role shares. This module only re-exports it, so ``groundstation.planner.minkowski`` imports
keep working; new code imports :mod:`ffcommon.minkowski`.
"""

from __future__ import annotations

from ffcommon.minkowski import (POINT_TOLERANCE_M, Box, GrownPolytope, Intrusion, configuration_obstacle, facet_gaps,
                                facet_tolerance, minkowski_box, point_intrusion)

__all__ = ["POINT_TOLERANCE_M", "Box", "GrownPolytope", "Intrusion", "configuration_obstacle", "facet_gaps",
           "facet_tolerance", "minkowski_box", "point_intrusion"]
