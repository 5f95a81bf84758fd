"""The one exception hierarchy of vlp-rig.

Every error a user can cause or meet derives from RigError, and also from the builtin it
resembles, so callers may catch either (the gpiozero habit).
"""


class RigError(Exception):
    """Root of every vlp-rig error."""


class ConfigError(RigError, ValueError):
    """A configuration, room or camera file is wrong; the message names the file and the key."""


class ImageError(RigError, ValueError):
    """An input image cannot be read or does not match the camera."""


class DeviceError(RigError, OSError):
    """A hardware device (camera, servo, display) failed or is unreachable."""


class ProtocolError(RigError, ValueError):
    """Bytes on a wire do not form a valid packet or frame."""
