#!/usr/bin/env bash
# COLMAP's CPU sparse mapper on the same photos and intrinsics as `iternet eval registration`
# (README "Placing views from photos"): a peer for the benchmark table, never a dependency.
#   scripts/bench_colmap.sh DATASET [OUT_DIR]   every scene of a generated dataset (iternet synth)
#   scripts/bench_colmap.sh --redwood [OUT_DIR] ../shared/data Redwood photos 00000, 00002, 00004
# Needs Debian's `colmap` (3.8, no CUDA): apt-get install colmap. Known intrinsics (PINHOLE,
# one camera, not refined), SIFT on the CPU, exhaustive matching, incremental mapper. COLMAP's
# scale is fitted to the ground truth (scripts/colmap_pose_errors.py), which favours it.
# Prints per-scene lines and a summary: views within 5° / 10 cm of the truth, median errors
# (unregistered views count as 180° / ∞), seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v colmap >/dev/null || { echo "colmap not found (apt-get install colmap)" >&2; exit 1; }
SRC="${1:?usage: bench_colmap.sh DATASET|--redwood [OUT_DIR]}"
OUT="${2:-colmap-bench}"
DATA="${ITERNET_SHARED_DATA:-../shared/data}/rgbd-frames"
rm -rf "$OUT"
mkdir -p "$OUT"
HERE=$(pwd)

run_scene() { # name dir-with-images/ gt.json "fx,fy,cx,cy"
  local name=$1 dir=$2 gt=$3 params=$4 t0 t1
  t0=$(date +%s.%N)
  (
    cd "$dir"
    colmap feature_extractor --database_path db.db --image_path images \
      --ImageReader.camera_model PINHOLE --ImageReader.single_camera 1 \
      --ImageReader.camera_params "$params" --SiftExtraction.use_gpu 0 >log.txt 2>&1
    colmap exhaustive_matcher --database_path db.db --SiftMatching.use_gpu 0 >>log.txt 2>&1
    mkdir -p sparse
    colmap mapper --database_path db.db --image_path images --output_path sparse \
      --Mapper.ba_refine_focal_length 0 --Mapper.ba_refine_principal_point 0 \
      --Mapper.ba_refine_extra_params 0 >>log.txt 2>&1 || true
    if [ -d sparse/0 ]; then
      mkdir -p txt && colmap model_converter --input_path sparse/0 --output_path txt \
        --output_type TXT >>log.txt 2>&1
    fi
  )
  t1=$(date +%s.%N)
  python3 "$HERE/scripts/colmap_pose_errors.py" "$dir/txt/images.txt" "$gt" |
    python3 -c "import json,sys; r=json.load(sys.stdin); r['scene']='$name'; r['seconds']=$t1-$t0; print(json.dumps(r))" \
      >>"$OUT/results.jsonl"
  tail -1 "$OUT/results.jsonl"
}

if [ "$SRC" = "--redwood" ]; then
  d="$OUT/redwood"
  mkdir -p "$d/images"
  for i in 00000 00002 00004; do cp "$DATA/redwood/color/$i.jpg" "$d/images/"; done
  python3 - "$DATA/redwood/trajectory.log" "$d/gt.json" <<'PY'
import json, sys
rows = [l.split() for l in open(sys.argv[1]) if l.strip()]
poses = {}
for k in range(0, len(rows), 5):
    poses[int(rows[k][0])] = [[float(x) for x in r] for r in rows[k + 1:k + 5]]
names = ["00000.jpg", "00002.jpg", "00004.jpg"]
json.dump({"names": names, "T_world_from_camera": [poses[0], poses[2], poses[4]]}, open(sys.argv[2], "w"))
PY
  run_scene redwood "$d" "$d/gt.json" "525,525,319.5,239.5"
else
  for scene in "$SRC"/scenes/*/; do
    s=$(basename "$scene")
    d="$OUT/$s"
    mkdir -p "$d/images"
    for v in "$scene"views/*/; do cp "$v/rgb.png" "$d/images/$(basename "$v").png"; done
    python3 - "$scene" "$d/gt.json" >"$d/params.txt" <<'PY'
import json, os, sys
scene = sys.argv[1]
views = sorted(os.listdir(os.path.join(scene, "views")))
cams = [json.load(open(os.path.join(scene, "views", v, "camera.json"))) for v in views]
json.dump({"names": [v + ".png" for v in views],
           "T_world_from_camera": [c["T_world_from_camera"] for c in cams]}, open(sys.argv[2], "w"))
k = cams[0]["intrinsics"]
print(f'{k["fx"]},{k["fy"]},{k["cx"]},{k["cy"]}')
PY
    run_scene "$s" "$d" "$d/gt.json" "$(cat "$d/params.txt")"
  done
fi

python3 - "$OUT/results.jsonl" <<'PY'
import json, math, sys
rs = [json.loads(l) for l in open(sys.argv[1])]
views = [v for r in rs for v in r["views"]]
rot = sorted(v["rot_deg"] for v in views)
tr = sorted(v["trans_m"] if v["trans_m"] is not None else math.inf for v in views)
med = lambda xs: (xs[(len(xs) - 1) // 2] + xs[len(xs) // 2]) / 2 if xs else math.nan
ok = sum(r["success"] for r in rs)
print(f"colmap: {ok}/{len(views)} views within 5° / 10 cm, median {med(rot):.2f}° / "
      f"{med(tr) * 100:.1f} cm, {sum(r['seconds'] for r in rs):.1f} s over {len(rs)} scenes "
      f"({sum(1 for r in rs if r['registered'] == 0)} without a model)")
PY
