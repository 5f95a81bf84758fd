"""Where the control socket lives when the config's is the service's and the service is not here.

The default `[daemon] socket`, /run/vlp-rig/ctl.sock, is in the folder the systemd unit creates
(RuntimeDirectory=vlp-rig). A command run by hand (`vlp-rig track` on the rig's camera) with
that default and no such folder does not create it (as root it could, and would leave a
system folder behind that nothing owns): it serves on a folder of the user's own instead, the
user's runtime folder ($XDG_RUNTIME_DIR/vlp-rig) or /tmp/vlp-rig-UID, and says so once.
`vlp-rig ctl` without --socket looks there too when the service's socket is not there.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

from rig.config import SCHEMA

log = logging.getLogger("rig.service")

SERVICE_SOCKET = Path(SCHEMA["daemon"]["socket"].default)


def fallback_socket() -> Path:
    """The socket in a runtime folder of this user's own."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / "vlp-rig" / SERVICE_SOCKET.name
    return Path(tempfile.gettempdir()) / f"vlp-rig-{os.getuid()}" / SERVICE_SOCKET.name


def serving_socket(configured: str | Path) -> Path:
    """The socket a command run by hand serves on: the configured one, unless it is the
    service's default and the service's folder is not there (then fallback_socket, said once)."""
    configured = Path(configured)
    if configured != SERVICE_SOCKET or configured.parent.is_dir():
        return configured
    chosen = fallback_socket()
    log.warning("%s does not exist (the vlp-rig service creates it); serving the control socket on %s "
                "instead (`vlp-rig ctl` finds it there)", configured.parent, chosen)
    return chosen


def client_socket(configured: str | Path) -> Path:
    """The socket `vlp-rig ctl` talks to: the configured one, or, for the service's default
    when that is not there, the fallback a command run by hand serves on."""
    configured = Path(configured)
    if configured == SERVICE_SOCKET and not configured.exists() and fallback_socket().exists():
        return fallback_socket()
    return configured
