"""P2D-NDT localisation against a prior map (Magnusson 2009; the method of PCL's
NormalDistributionsTransform, re-implemented with numba kernels)."""

from pipeline.ndt.config import NdtConfig, NeighborSearch
from pipeline.ndt.registration import NdtResult, preprocess_scan, register
from pipeline.ndt.sequence import LocalizationResult, PoorMatch, localize_each, localize_sequence
from pipeline.ndt.sources import InitialPose, initial_from_bag, localize_bag, localize_folder
from pipeline.ndt.voxel_map import NdtMap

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
