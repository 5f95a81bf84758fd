"""vlp-rig: the receiver of a camera-based visible-light positioning system.

Importing this package touches no hardware and imports no camera library; backends are loaded
only when a command asks for them.
"""

__version__ = "0.1.0"
