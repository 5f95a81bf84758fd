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

# the luminaire detector, committed as models/led_detector.onnx (see models/led_detector.md):
# simulated frames of three appearances, and border-heavy ones (--cut: some luminaire 34-85 % in
# the frame) of two, labelled by the pipeline, one tiny detector on them
DET=out/detector
for spec in thesis-grid:60:11 thesis-ring:80:12 centred-crop:80:13; do
    IFS=: read -r name count seed <<< "$spec"
    [ -d "$DET/sim-$name" ] || $BIN/vlp-rig simulate --scenario "$name" --count "$count" --seed "$seed" --out "$DET/sim-$name"
done
for spec in thesis-grid:40:14 thesis-ring:40:15; do
    IFS=: read -r name count seed <<< "$spec"
    [ -d "$DET/sim-$name-cut" ] || $BIN/vlp-rig simulate --scenario "$name" --count "$count" --cut --seed "$seed" \
        --out "$DET/sim-$name-cut"
done
[ -d "$DET/labelled" ] || $BIN/vlp-rig label "$DET"/sim-thesis-grid "$DET"/sim-thesis-ring "$DET"/sim-centred-crop \
    "$DET"/sim-thesis-grid-cut "$DET"/sim-thesis-ring-cut --out "$DET/labelled" --no-flips --val-fraction 0.1 --seed 1
$BIN/vlp-rig train-detector "$DET/labelled" --imgsz 672x896 --epochs 45 --batch 8 --seed 1 \
    --cache "$DET/frames_672x896.npz" --out models/led_detector.onnx
# its model card's test: boxes, names and positions on the bench's simulated frames (border: three
# seeds, 48 frames), and on 8-bit ISP frames with their cut camera; positions both ways (the
# outlines in the boxes, the default, and the box centres, the thesis's way)
[ -d "$DET/test-centred-crop" ] || $BIN/vlp-rig simulate --scenario centred-crop --count 16 --seed 21 --margin 0 \
    --out "$DET/test-centred-crop"
for centres in outline box; do
    $BIN/vlp-rig bench --yolo builtin:led_detector --yolo-centres $centres --scenario thesis-grid --scenario border \
        --scenario thesis-ring
    for seed in 1 2; do
        $BIN/vlp-rig bench --yolo builtin:led_detector --yolo-centres $centres --scenario border --seed $seed
    done
    $BIN/vlp-rig bench --yolo builtin:led_detector --yolo-centres $centres --data "$DET/test-centred-crop"
done
