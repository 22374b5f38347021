#!/usr/bin/env bash
# Runs the bundled model on the real photos of ../shared/data/rgbd-frames and scores the
# predicted depth against the sensors (README "Real photos", `iternet eval real`).
#   scripts/real_photos.sh [OUT_DIR]    (default: real-photos/)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${ITERNET_SHARED_DATA:-../shared/data}/rgbd-frames"
OUT="${1:-real-photos}"
BIN=target/release/iternet
cargo build --release --quiet
rm -rf "$OUT"
mkdir -p "$OUT"

# Redwood: three photos of one room → a labelled 3D scene (+ contact sheet).
cargo run --release --quiet -p iternet-recon --example reconstruct_photos -- \
  "$OUT/redwood" "$DATA"/redwood/color/00000.jpg "$DATA"/redwood/color/00002.jpg "$DATA"/redwood/color/00004.jpg
# The single NYU / SUN / TUM photos, one by one (single-view reconstructions).
for ds in NYU SUN TUM; do
  img=$(ls "$DATA"/single/${ds}_color.*)
  cargo run --release --quiet -p iternet-recon --example reconstruct_photos -- "$OUT/$ds" "$img"
done

# Depth of every real frame against its sensor: metric, median-scaled, scale ratio, pictures.
$BIN -q eval real --out "$OUT/score"
