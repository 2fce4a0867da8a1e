"""Returns seen only through a surface: a voxel whose latest observer's line of sight to it crosses a planar
patch of the map, the voxel well beyond it, was seen through glass (a mirror ghost: what the pane reflected,
reported along the beam, or what is behind the pane). The mirror ghosts behind a glass facade are consistent from
every pose (a plane mirror's image does not depend on the viewpoint), so the prior map holds them too and neither
the support test nor the carving removes them; the pane itself is sparse (most beams pass it), so the patches are
planes fitted per 1 m cell rather than the occupied cells a line of sight meets."""

from __future__ import annotations

import numpy as np
from lidarbench.pipeline.mapping.config import SeeThroughConfig


def seen_through(points: np.ndarray, observers: np.ndarray, config: SeeThroughConfig) -> np.ndarray:
    """(N,) bool: the `points` (map frame) that the line from their observer (N, 3) meets a planar patch of
    `points` before, by config (see SeeThroughConfig)."""
    from lidarbench.pipeline.mapping.voxel_hash import cell_planes, through_planes

    if not config.enabled or not len(points):
        return np.zeros(len(points), dtype=bool)
    patches = cell_planes(points, config.plane_cell_m)
    planar = (patches.counts >= config.plane_min_points) & (patches.flatness <= config.plane_max_flatness)
    planar &= np.sqrt(3.0 * patches.variances[:, 1]) >= config.plane_min_half_m  # the lesser in-plane spread
    return through_planes(points, observers, patches.subset(planar), config.plane_cell_m, config.min_behind_m,
                          config.end_margin_m, config.max_range_m, config.plane_edge_m)  # fmt: skip
