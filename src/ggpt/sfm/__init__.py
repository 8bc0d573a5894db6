"""The SfM stage: sparse BA from the prior and batched DLT of every trusted dense match (paper Sec. 3.1).

``run_sfm(views, prior, matches, SfMConfig())`` is the stage; its rooms are ``masks`` (M, M_BA,
M_DLT), ``anchors`` (saliency registry, n_BA anchors per view), ``tracks``, ``bundle_adjustment``
(pycolmap / Ceres), ``triangulation`` (closed-form batched DLT and its filters) and ``guidance``
(X_s projected into its views, the links x_{d->s}).
"""

from ggpt.sfm.anchors import SALIENCY, AnchorConfig, register_saliency, saliency, select_anchors
from ggpt.sfm.bundle_adjustment import BAConfig, BAResult, bundle_adjust
from ggpt.sfm.guidance import guidance_maps, link_pixels
from ggpt.sfm.masks import MaskConfig, cycle_mask, match_masks
from ggpt.sfm.pipeline import SfMConfig, excluded_views, run_sfm, triangulate_views
from ggpt.sfm.tracks import Tracks, tracks_from_anchors, view_tracks
from ggpt.sfm.triangulation import DLTConfig, filter_points, fundamental_matrices, triangulate_dlt

__all__ = [
    "SALIENCY", "AnchorConfig", "register_saliency", "saliency", "select_anchors",
    "BAConfig", "BAResult", "bundle_adjust",
    "guidance_maps", "link_pixels",
    "MaskConfig", "cycle_mask", "match_masks",
    "SfMConfig", "excluded_views", "run_sfm", "triangulate_views",
    "Tracks", "tracks_from_anchors", "view_tracks",
    "DLTConfig", "filter_points", "fundamental_matrices", "triangulate_dlt",
]
