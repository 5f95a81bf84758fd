"""The positioning pipeline: one frame in, the camera's 6-DOF pose in the room out.

`Locator` / `LocateResult` are the API (see locator.py, which wires the stages; the records
between them are in results.py, the centre and pose stages in centre_stage.py and pose_stage.py,
and a stream's fast path in tracking.py). The stages' building blocks are exported for reuse:
`detect_regions` (luminaire regions from a frame), `RowProfile` / `estimate_frequency` /
`FrequencyDecoder` (blink frequency and LED ID, the `IdClassifier` interface a learned model
implements too), `measure_region` / `find_outline` / `fit_circle` / `refine_on_plane` (centres),
`solve_pose` (robust PnP) and `FrameView` / `load_file` (input).
"""

from rig.vision.centre import (RegionMeasurement, distort_px, find_outline, fit_circle, measure_region,
                               refine_on_plane, undistort_px)
from rig.vision.decode import (FrequencyDecoder, FrequencyEstimate, IdClassifier, RowProfile, combine_scores,
                               estimate_frequency, frequency_band)
from rig.vision.detect import DetectorSettings, Region, detect_regions, nominal_diameter_px
from rig.vision.frames import IMAGE_SUFFIXES, FrameView, decode_bytes, image_to_view, load_file
from rig.vision.kalman import ConstantVelocityFilter
from rig.vision.locator import LedFix, LocateResult, Locator
from rig.vision.pnp import PoseSolution, solve_pose

__all__ = [
    "ConstantVelocityFilter", "DetectorSettings", "FrameView", "FrequencyDecoder", "FrequencyEstimate",
    "IMAGE_SUFFIXES", "IdClassifier", "LedFix", "LocateResult", "Locator", "PoseSolution", "Region",
    "RegionMeasurement", "RowProfile", "combine_scores", "decode_bytes", "detect_regions", "distort_px",
    "estimate_frequency", "find_outline", "fit_circle", "frequency_band", "image_to_view", "load_file",
    "measure_region", "nominal_diameter_px", "refine_on_plane", "solve_pose", "undistort_px",
]
