"""P2D-NDT localisation against a prior map (Magnusson 2009; the method of PCL's
NormalDistributionsTransform, re-implemented with numba kernels)."""

from lidarbench.pipeline.ndt.config import NdtConfig, NeighborSearch
from lidarbench.pipeline.ndt.registration import NdtResult, preprocess_scan, register
from lidarbench.pipeline.ndt.sequence import LocalizationResult, PoorMatch, localize_each, localize_sequence
from lidarbench.pipeline.ndt.sources import InitialPose, initial_from_bag, localize_bag, localize_folder
from lidarbench.pipeline.ndt.voxel_map import NdtMap

__all__ = [
    "InitialPose",
    "LocalizationResult",
    "NdtConfig",
    "NdtMap",
    "NdtResult",
    "NeighborSearch",
    "PoorMatch",
    "initial_from_bag",
    "localize_bag",
    "localize_each",
    "localize_folder",
    "localize_sequence",
    "preprocess_scan",
    "register",
]
