"""The CNN + decoder vote is never worse than its parts: a decoder without evidence abstains.

The decoder has no evidence when the detector finds no disc in the crop's window or the disc has
too few rows for stripes; voting zero there vetoed the CNN on short discs cut by the border.
"""

from __future__ import annotations

import numpy as np

from rig.vision.decode import Decoded, FrequencyEstimate, combine_scores, vote

LEARNED = np.array([0.02, 0.95, 0.01, 0.0])


def test_a_decoder_without_a_measurement_abstains():
    uniform = np.full(4, 0.25)
    assert np.array_equal(vote(Decoded(None, uniform, -1, "too few rows to measure stripes"), LEARNED), LEARNED)
    assert np.array_equal(vote(None, LEARNED), LEARNED)          # no disc found at all


def test_a_measured_unmodulated_light_still_vetoes():
    est = FrequencyEstimate(frequency_hz=1800.0, sigma_hz=40.0, amplitude=0.02, explained=0.01, rows=120)
    voted = vote(Decoded(est, np.zeros(4), -1, "not modulated"), LEARNED)
    assert voted.max() < 0.6                                     # below the decision threshold


def test_two_stages_that_agree_vote_as_the_product():
    physics = np.array([0.0, 0.9, 0.05, 0.0])
    est = FrequencyEstimate(frequency_hz=1500.0, sigma_hz=20.0, amplitude=1.1, explained=0.9, rows=160)
    assert np.allclose(vote(Decoded(est, physics, 1), LEARNED), combine_scores(physics, LEARNED))
    assert vote(Decoded(est, physics, 1), LEARNED).argmax() == 1


def test_the_id_benchmark_counts_an_abstaining_decoder_as_no_vote(room, camera):
    """On simulated test crops, one of them with a decoder that found nothing: the vote keeps the
    CNN's answer there, so it scores at least as well as either part."""
    from rig.learn import id_benchmark as benchmark
    from rig.vision.locator_choice import resolve_model

    _, test = benchmark.simulated_sets(room, camera, 0, 2, seed=5)
    test.hooked[0] = None
    report = benchmark.evaluate(resolve_model("builtin:led_id_small"), test)
    assert report["decoder"]["abstained"] >= 1
    assert report["vote"]["accuracy"] >= max(report["cnn"]["accuracy"], report["decoder"]["accuracy"])
