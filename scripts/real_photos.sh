#!/usr/bin/env bash
# Runs the bundled model on the real photos of ../shared/data/rgbd-frames and scores the
# predicted depth against the sensors' depth (README "Real photos").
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

# Depth against the sensors (final iteration; ground truth as each dataset stores it).
score() { # name pred.png gt.png gt-scale
  mkdir -p "$OUT/score/$1/pred" "$OUT/score/$1/gt"
  cp "$2" "$OUT/score/$1/pred/$1.png"
  cp "$3" "$OUT/score/$1/gt/$1.png"
  $BIN -q eval depth --pred "$OUT/score/$1/pred" --gt "$OUT/score/$1/gt" --gt-depth-scale "$4" --json "$OUT/score/$1.json"
}
for i in 0 2 4; do
  score redwood$i "$OUT/redwood/views/0$((i / 2))_0000${i}_depth_k3.png" "$DATA/redwood/depth/0000${i}.png" 1000
done
score SUN "$OUT/SUN/views/00_SUN_color_depth_k3.png" "$DATA/single/SUN_depth.png" sun
score TUM "$OUT/TUM/views/00_TUM_color_depth_k3.png" "$DATA/single/TUM_depth.png" tum
