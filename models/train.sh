#!/usr/bin/env bash
# Trains, exports and judges the LED-ID CNNs on simulated crops, exactly as the model card says.
# Needs the train extra (.venv/bin/pip install -e '.[train]'); one torch thread, so one core stays free.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
# the small model for the Pi on fixed-time crops (its default recipe), committed as models/led_id_small.onnx
$BIN/vlp-rig train --simulate 800 --test-per-class 400 --epochs 25 --seed 1 \
    --out models/led_id_small.onnx --report out/led_id_small_report
# the thesis's network (Table 4.5; 46 M parameters, ~184 MB): not committed, written under out/
$BIN/vlp-rig train --arch thesis --simulate 800 --test-per-class 200 --no-decoder --epochs 3 --seed 1 \
    --out out/led_id_thesis.onnx --report out/led_id_thesis_report
