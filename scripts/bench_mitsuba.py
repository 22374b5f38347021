#!/usr/bin/env python3
"""Side-by-side render benchmark: iternet's path tracer vs Mitsuba 3 on the same scene.

Optional dependency: `pip install mitsuba` (its LLVM variants also need Debian's libllvm19:
`apt-get install libllvm19`; the script points DRJIT_LIBLLVM_PATH at it when present).

Usage: python3 scripts/bench_mitsuba.py [--iternet target/release/iternet] [--variant llvm_ad_rgb]
       [--width 320 --height 240 --spp 64 --max-depth 5 --threads 2]

It runs `iternet bench render --export DIR --json F` (the fixed benchmark room with plain
diffuse materials), loads the exported meshes into Mitsuba with the `path` integrator at the same
resolution, spp and max depth (diffuse BSDFs, one-sided area emitters, box pixel filter),
times a second render after a warm-up (so JIT compilation is excluded), and prints both
throughputs in million samples per CPU-second, their ratio, and the mean-radiance difference.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iternet", default="target/release/iternet")
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--max-depth", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()

    llvm = "/usr/lib/x86_64-linux-gnu/libLLVM-19.so.1"
    if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(llvm):
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm

    work = tempfile.mkdtemp(prefix="iternet-bench-")
    result = os.path.join(work, "iternet.json")
    subprocess.run([a.iternet, "-q", "bench", "render", "--width", str(a.width), "--height", str(a.height),
                    "--spp", str(a.spp), "--max-depth", str(a.max_depth), "--threads", str(a.threads),
                    "--export", work, "--json", result], check=True)
    ours = json.load(open(result))
    spec = json.load(open(os.path.join(work, "bench_scene.json")))

    import drjit as dr
    import mitsuba as mi
    mi.set_variant(a.variant)
    if hasattr(dr, "set_thread_count"):
        dr.set_thread_count(a.threads)
    scene = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": a.max_depth},
        "sensor": {
            "type": "perspective",
            "fov": spec["hfov_deg"], "fov_axis": "x",
            "to_world": mi.ScalarTransform4f().look_at(origin=spec["origin"], target=spec["target"], up=spec["up"]),
            "film": {"type": "hdrfilm", "width": a.width, "height": a.height, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": a.spp},
        },
    }
    for i, m in enumerate(spec["meshes"]):
        shape = {"type": "obj", "filename": os.path.join(work, m["file"]), "face_normals": True,
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": m["reflectance"]}}}
        if any(e > 0 for e in m["emission"]):
            shape["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": m["emission"]}}
            shape["bsdf"] = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0, 0, 0]}}
        scene[f"mesh{i}"] = shape
    s = mi.load_dict(scene)
    img = mi.render(s, spp=a.spp, seed=0)  # warm-up: compiles the kernels
    dr.eval(img)
    c0, t0 = time.process_time(), time.time()
    img = mi.render(s, spp=a.spp, seed=1)
    dr.eval(img)
    arr = img.numpy() if hasattr(img, "numpy") else __import__("numpy").array(img)
    cpu, wall = time.process_time() - c0, time.time() - t0
    samples = a.width * a.height * a.spp
    mts = samples / cpu / 1e6
    mean_m = arr.reshape(-1, arr.shape[-1])[:, :3].mean(axis=0)
    mean_o = ours["mean_radiance"]
    diff = [100 * (o - m) / m for o, m in zip(mean_o, mean_m)]
    print(f"scene: {ours['triangles']} triangles, {a.width}x{a.height}, {a.spp} spp, max depth {a.max_depth}, {a.threads} threads")
    print(f"iternet         : {ours['msamples_per_cpu_second']:.3f} M samples / CPU-s ({ours['wall_seconds']:.2f} s wall)")
    print(f"mitsuba {a.variant:<8}: {mts:.3f} M samples / CPU-s ({wall:.2f} s wall)")
    print(f"ratio iternet / mitsuba: {ours['msamples_per_cpu_second'] / mts:.2f}")
    print(f"mean radiance iternet {[round(x, 4) for x in mean_o]} vs mitsuba {[round(float(x), 4) for x in mean_m]} "
          f"({', '.join(f'{d:+.2f}%' for d in diff)})")


if __name__ == "__main__":
    sys.exit(main())
