#!/usr/bin/env bash
# The demo: the paper's whole pipeline on the bundled Helsinki OpenStreetMap extract, each
# stage a public `mafs` command a user can run alone:
#   1. map        a semantic map and its RGB rendering from OpenStreetMap    (mafs osm --image)
#   2. flights    a training flight, and the test flight as MP4 + DJI SRT      (mafs simulate --video)
#   3. extract    the test flight's video back into a georeferenced route    (mafs extract)
#   4. labels     EISeg annotations of training frames, from the simulator's true views
#                 (mafs annotations from-route) -> a training set              (mafs annotations convert)
#   5. model      SegFormer-B0 with the CPU recipe, exported to ONNX         (mafs train --recipe cpu, mafs export)
#   6. check      every route built                                          (mafs check)
#   7. localise   SWA-PF with the exported model, and the NCC baseline       (mafs localize)
#   8. report     one HTML page of it all                                    (mafs report)
# Usage: scripts/demo.sh [OUT]  (make demo runs it; MAFS=path/to/mafs to pick the command;
# DEMO_SCALE=toy runs the same sequence at toy size, as the integration test does).
set -euo pipefail
out=${1:-demo-output}
mafs=${MAFS:-.venv/bin/mafs}
scale=${DEMO_SCALE:-full}
if [ "$scale" = toy ]; then
    zoom=17; train_length=300; test_length=500; every_s=5; particles=2000
    frame_width=320; train_set="--set input_size=128 --set stages.0.epochs=2"; every_frame=2
else
    # the CPU recipe as it is (192 px input, 22 epochs) on ~125 annotated frames
    zoom=18; train_length=2500; test_length=2000; every_s=5; particles=5000
    frame_width=480; train_set=""; every_frame=1
fi
map="$out/helsinki/map"
mkdir -p "$out"
stage() { echo; echo "== $* ($(date -u +%H:%M:%S))"; }

stage "1. semantic map of central Helsinki (zoom $zoom) and its RGB rendering"
[ -f "$map/label.png" ] || "$mafs" osm data/osm/Helsinki.osm.pbf --map "$map" --zoom "$zoom" --image

stage "2. a training flight (frames to annotate) and the test flight at 200 m as video + SRT"
"$mafs" simulate "$map" --out "$out/helsinki/train-flight" --preset paper --seed 1 \
    --length "$train_length" --rate 0.5 --frame-width "$frame_width" --force --quiet
"$mafs" simulate "$map" --out "$out/helsinki/test-flight" --preset paper --seed 0 \
    --length "$test_length" --rate 0.2 --frame-width "$frame_width" --video 1 --force --quiet

stage "3. mafs extract: the test flight's MP4 + SRT -> a route, a frame every $every_s s"
"$mafs" extract "$out/helsinki/test-flight/video/flight.mp4" --out "$out/helsinki/200m" \
    --every-s "$every_s" --map "$map" --force --quiet

stage "4. EISeg annotations of the training frames (every $every_frame), then a training set"
"$mafs" annotations from-route "$out/helsinki/train-flight" --every "$every_frame" --out "$out/annotated"
"$mafs" annotations convert "$out/annotated" --out "$out/dataset"

stage "5. SegFormer-B0, the CPU recipe from scratch (the paper: 250 epochs from ImageNet), exported to ONNX"
# shellcheck disable=SC2086
"$mafs" train segformer --recipe cpu --data "$out/dataset" --out "$out/segformer" $train_set \
    --set val_every=1
"$mafs" export "$out/segformer/best.pt" --format onnx

stage "6. mafs check on every route"
"$mafs" check "$out/helsinki"

stage "7. localise the extracted flight: SWA-PF on the model's masks, and NCC on the RGB frames"
"$mafs" localize "$out/helsinki/200m" --model "$out/segformer/best.onnx" --particles "$particles" \
    --altitude-range 100-300 --save-particles --out "$out/swa-model" --quiet
"$mafs" localize "$out/helsinki/test-flight" --masks --particles "$particles" \
    --altitude-range 100-300 --save-particles --out "$out/swa-masks" --quiet
"$mafs" localize "$out/helsinki/200m" --method ncc --particles "$particles" \
    --altitude-range 100-300 --out "$out/ncc" --quiet

stage "8. mafs report"
"$mafs" report "$out/swa-model" "$out/swa-masks" "$out/ncc" --train "$out/segformer" \
    --title "mafs demo: Helsinki, 200 m" --out "$out/report.html"
echo
echo "Open $out/report.html (self-contained). Per run: metrics.json, trajectory.csv/.geojson/.gpx/.kml,"
echo "scored.csv, trajectory.png, error.png in $out/swa-model, $out/swa-masks and $out/ncc."
