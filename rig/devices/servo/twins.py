"""Each servo backend wired to its simulated twin: the rigs the shared behaviour tests run on.

`open_twin_rig(backend)` starts the twin at the far end of a pty (for `herkulex-bridge`, the
bridge firmware's own protocol core built for the host, then the DRS-0101 twin behind it) and
opens the real backend on it. Usable outside tests too, e.g. to try `vlp-rig servo` by hand.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

from rig.devices.servo import open_servo


def twin_backends() -> list[str]:
    return ["sim", "herkulex"]


@contextlib.contextmanager
def open_twin_rig(backend: str, **settings) -> Iterator[tuple]:
    """Yield (servo, twin); everything is closed and stopped afterwards."""
    with contextlib.ExitStack() as stack:
        if backend == "sim":
            servo = open_servo(backend="sim", **settings)
            twin = servo.twin
        elif backend == "herkulex":
            from rig.devices.servo.sim_drs0101 import SimulatedDRS0101

            twin = stack.enter_context(SimulatedDRS0101())
            servo = open_servo(backend="herkulex", port=twin.port, **settings)
        else:
            raise ValueError(f"no twin rig for servo backend {backend!r}")
        stack.callback(servo.close)
        yield servo, twin
