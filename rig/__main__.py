"""Allows `python -m rig` as a synonym of the `vlp-rig` console script."""

from rig.cli import main

raise SystemExit(main())
