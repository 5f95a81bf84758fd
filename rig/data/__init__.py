"""Embedded defaults: the thesis room, the thesis camera calibration, the default rig.toml."""
