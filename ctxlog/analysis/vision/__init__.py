"""Failure detection from video alone.

Frames are decoded at reduced size (libjpeg scaled decoding, ``cv2.IMREAD_REDUCED_COLOR_2/4/8``
chosen so the image is ~80 px wide) on a small thread pool (OpenCV releases the GIL); two
detectors read the result:

``ssim``
    Structural similarity between each analysed frame and the previous one, Gaussian-weighted as
    in Wang et al. 2004 (:mod:`.ssim`). A failure is a sharp drop: the dissimilarity
    ``1 - SSIM`` has a robust z-score (median / MAD over the log itself) above ``ssim_z``.

``dtw``
    The red block is found by an HSV colour threshold and its largest contour (:mod:`.frames`);
    its centroid track (normalized image coordinates, plus a "visible" channel) is aligned by
    dynamic time warping to a fault-free reference track of the same task (:mod:`.track`). The
    per-frame deviation along the warping path is compared with the largest deviation seen
    between fault-free demonstrations (``dtw_threshold``, learned); the excursion holding the
    largest deviation locates the failure (:mod:`.detectors`).

Which frames are analysed (every frame, every n-th, or coarse to fine) is the plan
(:mod:`.plan`: :func:`analyse_video`); :class:`VideoJob` runs it on a thread beside the
caller's own work. Frame times are capture times on the kinematics clock (ns), so failures map
directly onto the kinematic timeline. Confidences are in [0, 1].

Modules: ``frames`` (reading, decoding, the per-frame record), ``ssim``, ``track`` (block track,
DTW), ``plan`` (coarse plan, the analysis, the job), ``detectors``.
"""

from .detectors import Failure, dtw_failures, robust_z, ssim_failures, ssim_peak
from .frames import FrameSource, VideoAnalysis, auto_reduce
from .plan import REFINE_RATIO, VISION_MODES, VideoJob, analyse_video, first_pass_frames
from .ssim import ssim
from .track import dtw_deviation, dtw_path, medoid_reference, resample_track, track_frames

__all__ = [
    "REFINE_RATIO",
    "VISION_MODES",
    "Failure",
    "FrameSource",
    "VideoAnalysis",
    "VideoJob",
    "analyse_video",
    "auto_reduce",
    "dtw_deviation",
    "dtw_failures",
    "dtw_path",
    "first_pass_frames",
    "medoid_reference",
    "resample_track",
    "robust_z",
    "ssim",
    "ssim_failures",
    "ssim_peak",
    "track_frames",
]
