#!/usr/bin/env bash
# The demo: the main job end to end on the bundled Helsinki OpenStreetMap extract.
#   1. a semantic map from OpenStreetMap         (mafs osm)
#   2. a simulated 200 m flight over it           (mafs simulate, paper preset)
#   3. dataset integrity                          (mafs check)
#   4. global localisation with SWA-PF            (mafs localize) -> trajectory.png, error.png
#   5. the same flight localised by NCC           (baseline)
set -euo pipefail
out=${1:-demo-output}
mafs=.venv/bin/mafs
mkdir -p "$out"
echo "== 1. semantic map of central Helsinki (zoom 18, 0.30 m/px) from data/osm/Helsinki.osm.pbf"
[ -f "$out/helsinki/map/label.png" ] || "$mafs" osm data/osm/Helsinki.osm.pbf --map "$out/helsinki/map" --zoom 18 --image
echo "== 2. a 4 km flight at 200 m, a frame every 50 m, paper preset"
"$mafs" simulate "$out/helsinki/map" --out "$out/helsinki/200m" --preset paper --rate 0.2 --seed 0 --quiet
echo "== 3. mafs check"
"$mafs" check "$out/helsinki/200m"
echo "== 4. SWA-PF: 5,000 particles, uniform initialisation over the whole map"
"$mafs" localize "$out/helsinki/200m" --masks --particles 5000 --altitude-range 100-300 --out "$out/swa" --quiet
echo "== 5. baseline: NCC on the RGB frames"
"$mafs" localize "$out/helsinki/200m" --method ncc --particles 5000 --altitude-range 100-300 --out "$out/ncc" --quiet
echo
echo "Results: $out/swa/metrics.json, $out/swa/trajectory.png, $out/swa/error.png (and $out/ncc/)"
