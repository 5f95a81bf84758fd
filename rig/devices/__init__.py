"""Hardware behind small interfaces (base.py), each with real and simulated backends.

Backends are chosen by name from rig.toml and imported only when chosen, so importing `rig`
never touches hardware or imports picamera2.
"""
