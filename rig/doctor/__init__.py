"""`vlp-rig doctor`: the rig checks itself, from the operating system to each device, and says
how to mend what it finds.

report.py holds the check records and how they are printed and scored (pure); host.py checks
the computer (OS, Python, numpy against apt's compiled modules, picamera2's import, groups, disk,
the service); devices.py checks each device through the same backends the rig uses, given
ports or openers, so each failure can be shown on a twin; cli.py wires them to a config.
"""
