"""Metrics (paper supplementary C.3, D) and the evaluation command."""

from ggpt.eval.metrics import (
    accuracy_completeness,
    align_to_gt,
    auc,
    depth_metrics,
    evaluate_points,
    evaluate_prior,
    pose_auc,
    relative_pose_errors,
)

__all__ = ["accuracy_completeness", "align_to_gt", "auc", "depth_metrics", "evaluate_points", "evaluate_prior", "pose_auc",
           "relative_pose_errors"]
