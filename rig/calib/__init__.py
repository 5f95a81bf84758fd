"""Calibration tools: camera intrinsics from a checkerboard, the sensor's row time from one LED of
known frequency, and a check of the room survey (LED positions) from captures at known points."""
