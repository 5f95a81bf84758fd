"""Capture sessions: the state machine that turns the servo and captures (session.py), the
session's folder and manifest (layout.py), and raw frames to DNG/TIFF/JSON files (files.py)."""
