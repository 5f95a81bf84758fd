"""One disc per ID: the room's IDs assigned over all the discs of a frame at once.

Each disc that the decoder (or the vote) names has a score per room LED, the rest of its mass
being "none of them". The assignment minimises the frame's joint -log score, one disc per LED and
a "none" column per disc (scipy's linear_sum_assignment), so a second disc at an LED's frequency
(a reflection, a glint) stays unassigned. Only an LED a disc scores at least `min_score` for is
open to it: the decision threshold a disc passed to be named holds in the assignment too.

Where a losing disc is about as likely as the winner (the swap costs less than `tie_nats`), the
likelihoods cannot tell a reflection from the LED: both go on and the pose decides, which one it
rests on being the LED (rig.vision.pose_stage reports the other).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

ASSIGN_TIE_NATS = 2.0       # a swap that costs less than this is a tie the pose decides
_FORBIDDEN = 1e9            # the cost of a pairing that is not open (finite: the solver needs a solution)


def assign_ids(scores: list[np.ndarray], tie_nats: float = ASSIGN_TIE_NATS,
               min_score: float = 0.6) -> tuple[list[int], dict[int, tuple[int, float]]]:
    """The discs that keep an ID (indices into `scores`, likeliest first: the winner of each LED,
    and at most one disc that ties it), and for every other disc whose ID another holds, that
    disc and how many nats less likely the frame is with the two swapped (a disc open to no ID
    is in neither)."""
    if not scores:
        return [], {}
    s = np.asarray(scores, np.float64)
    n, m = s.shape
    best = np.argmax(s, axis=1)
    led_cost = np.where(s >= min_score, -np.log(np.maximum(s, 1e-300)), _FORBIDDEN)
    none_cost = -np.log(np.clip(1.0 - s.sum(axis=1), 1e-6, 1.0))
    cost = np.hstack([led_cost, np.where(np.eye(n, dtype=bool), none_cost[:, None], _FORBIDDEN)])
    rows, cols = linear_sum_assignment(cost)
    holder = {int(c): int(r) for r, c in zip(rows, cols) if c < m}
    kept = list(holder.values())
    losers: dict[int, tuple[int, float]] = {}
    tied: dict[int, tuple[float, int]] = {}       # per LED, the closest loser within tie_nats
    for i in range(n):
        if i in kept:
            continue
        j = int(best[i])
        if j not in holder:               # below the threshold and nobody holds it: not named
            continue
        h = holder[j]
        nats = float(led_cost[i, j] + none_cost[h] - led_cost[h, j] - none_cost[i])
        losers[i] = (h, nats)
        if nats < tie_nats and (j not in tied or nats < tied[j][0]):
            tied[j] = (nats, i)
    for _, i in tied.values():
        kept.append(i)
        del losers[i]
    kept.sort(key=lambda i: -float(s[i, best[i]]))
    return kept, losers
