"""The shipped LED-ID CNN inside the Locator: it reads the region's crop at the crop's own row time.

The Locator measures a region on a crop at a fraction of the sensor's rows (2x for the thesis
camera), so each crop row spans that many row times; the fixed-time recipe must be given that,
or the window doubles and every stripe looks twice as short (LED7 named LED14, and the vote
then vetoes the decoder's right answers).
"""

from __future__ import annotations

import pytest

pytest.importorskip("onnxruntime")

from rig.sim import scenarios as sc
from rig.vision.locator import Locator
from rig.vision.locator_choice import MODELS_DIR, load_classifier


@pytest.mark.slow                  # a full-resolution render
@pytest.mark.skipif(not (MODELS_DIR / "led_id_small.onnx").is_file(), reason="models/led_id_small.onnx absent")
@pytest.mark.parametrize("mode", ["replace", "vote"])
def test_the_cnn_names_every_luminaire_of_a_full_frame(mode):
    scenario = sc.build("thesis-grid")
    frame = scenario.render(0)
    classifier = load_classifier(MODELS_DIR / "led_id_small.onnx", scenario.room, mode)
    result = Locator(scenario.room, scenario.camera, classifier=classifier).locate_bayer(
        frame.bayer, frame.sensor.pattern, frame.sensor.black_level)
    truth = {led.id: led.center_px for led in frame.leds}
    whole = {led.id for led in frame.leds if led.visible_fraction >= 0.999}
    assert result.ok, result.reason
    named = list(result.leds) + list(result.dropped)
    assert whole <= {f.id for f in named}
    for fix in named:                          # each name is the luminaire's that is there
        x, y = truth[fix.id]
        assert abs(fix.center_px[0] - x) < 40 and abs(fix.center_px[1] - y) < 40, fix.id
