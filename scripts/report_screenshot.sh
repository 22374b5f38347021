#!/usr/bin/env bash
# Reproduces the README's report screenshot (docs/images/demo_report.png): runs `iternet demo`
# with its defaults and photographs report.html in headless Chromium (Debian `chromium`,
# SwiftShader WebGL) at 1280×900.
#   scripts/report_screenshot.sh [OUT.png] [DEMO_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-docs/images/demo_report.png}"
demo="${2:-target/report-screenshot-demo}"
cargo run --release -- demo --out "$demo" --force
chromium --headless=new --no-sandbox --disable-gpu --enable-unsafe-swiftshader \
  --use-angle=swiftshader --window-size=1280,900 --virtual-time-budget=10000 \
  --screenshot="$(realpath -m "$out")" "file://$(realpath "$demo")/report.html"
echo "wrote $out"
