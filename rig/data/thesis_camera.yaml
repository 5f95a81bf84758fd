%YAML:1.0
---
# The thesis calibration (chapter 4), restated for the IMX219's full 3280x2464 frame.
# The thesis calibrated 1632x1632 letterboxed images: 3264x2464 halved to 1632x1232 and padded
# 200 px top and bottom. Here: focal lengths doubled; cy = 2 * (819.7536 - 200); cx doubled plus
# 8 px, taking the thesis's 3264-px frame as the 3280-px sensor frame less 8 px on each side (an
# assumption). Distortion is unchanged (it acts on normalised coordinates).
# Timing is today's libcamera IMX219 full-resolution mode: a 3448-px line at 182.4 MHz
# (18.904 us per row) and the driver's minimum exposure of 4 lines. The thesis's old stack gave
# 18 us rows and a 9 us exposure: pass those with --row-time-us/--exposure-us or a camera file.
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 2577.251, 0., 1634.5918, 0., 2581.2896, 1239.5072, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.2172, -0.6233, -0.0008, -0.0004, 0.5242 ]
image_width: 3280
image_height: 2464
row_time_us: 18.904
exposure_us: 75.616
