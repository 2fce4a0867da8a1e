"""Trajectory evaluation with evo 1.38.1's semantics: association, alignment, APE/RPE, KITTI
segments, a Hilti-style points score and a diverged rule. Import-light (numpy only)."""

from lidarbench.pipeline.evaluation.alignment import Alignment, AlignmentError, AlignMethod
from lidarbench.pipeline.evaluation.api import (
    ApeConfig,
    ApeResult,
    RpeConfig,
    RpeResult,
    apply_extrinsic,
    evaluate_ape,
    evaluate_rpe,
)
from lidarbench.pipeline.evaluation.diverged import DivergedRule
from lidarbench.pipeline.evaluation.errors import EvaluationError
from lidarbench.pipeline.evaluation.kitti import KittiResult
from lidarbench.pipeline.evaluation.metrics import DeltaUnit, PoseRelation
from lidarbench.pipeline.evaluation.points import PointsScore
from lidarbench.pipeline.evaluation.sync import Association, AssociationError, associate

__all__ = [
    "AlignMethod",
    "Alignment",
    "AlignmentError",
    "ApeConfig",
    "ApeResult",
    "Association",
    "AssociationError",
    "DeltaUnit",
    "DivergedRule",
    "EvaluationError",
    "KittiResult",
    "PointsScore",
    "PoseRelation",
    "RpeConfig",
    "RpeResult",
    "apply_extrinsic",
    "associate",
    "evaluate_ape",
    "evaluate_rpe",
]
