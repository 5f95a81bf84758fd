"""The benches, above the pipeline and the live stream: `locate.py` (the Locator on rendered
scenarios or a simulated folder, against their truth), `track.py` (the live stream's bench),
`real.py` (the real photographs against what is known about them), `suite.py` (what each mode of
`vlp-rig bench` runs) and `cli.py` (`vlp-rig bench`).
"""
