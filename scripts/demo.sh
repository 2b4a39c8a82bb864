#!/usr/bin/env bash
# The demo: the longest end-to-end path on bundled sample data.
set -euo pipefail
out=${1:-demo-output}
mafs=.venv/bin/mafs
mkdir -p "$out"
echo "== mafs check on the bundled sample datasets"
for dataset in data/samples/*/; do
    [ -d "$dataset" ] && "$mafs" check "$dataset"
done
