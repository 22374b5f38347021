# Probe: with the TRUE rotation, how well do wall/floor plane offsets of the predicted depth
# give the translation between two views? (ceiling on a plane-based translation for the
# structure path). usage: plane_translation_probe.py DATASET PRED_DIR scene...
import json, sys, numpy as np
from PIL import Image
ds, pred = sys.argv[1], sys.argv[2]
DIRS = {'+x': np.array([1, 0, 0.]), '-x': np.array([-1, 0, 0.]), '+y': np.array([0, 1, 0.]),
        '-y': np.array([0, -1, 0.]), 'floor': np.array([0, 0, 1.])}
def load(scene, v, src):
    vd = f'{ds}/scenes/{scene}/views/{v:02d}'
    cam = json.load(open(f'{vd}/camera.json')); K = cam['intrinsics']; T = np.array(cam['T_world_from_camera'])
    if src == 'gt':
        d = np.array(Image.open(f'{vd}/depth.png')).astype(float) / 1000; lab = np.array(Image.open(f'{vd}/label.png'))
    else:
        d = np.array(Image.open(f'{pred}/{scene}/{v:02d}.png')).astype(float) / 1000; lab = np.array(Image.open(f'{pred}/{scene}/{v:02d}_labels.png'))
    h, w = d.shape; u, vv = np.meshgrid(np.arange(w), np.arange(h))
    X = np.stack([(u - K['cx']) / K['fx'] * d, (vv - K['cy']) / K['fy'] * d, d], -1)
    Xw = X @ T[:3, :3].T  # rotated, camera-centred
    # normals from neighbours
    dx = np.zeros_like(Xw); dy = np.zeros_like(Xw); dx[:, 1:-1] = Xw[:, 2:] - Xw[:, :-2]; dy[1:-1] = Xw[2:] - Xw[:-2]
    n = np.cross(dx, dy); n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    return Xw, n, lab, d > 0, T
def offsets(Xw, n, lab, valid):
    out = {}
    for k, a in DIRS.items():
        want = 2 if k == 'floor' else 1
        m = valid & (lab == want) & ((n @ a) ** 2 > 0.9 ** 2)
        o = Xw[m] @ a
        # inward normal points toward the camera: plane ahead along -a, offset negative
        o = o[o < -0.1]
        if len(o) > 200:
            out[k] = (np.median(o), np.percentile(o, 75) - np.percentile(o, 25), len(o))
    return out
for scene in sys.argv[3:]:
    for src in ['gt', 'pred']:
        V = [load(scene, v, src) for v in range(4)]
        O = [offsets(*x[:4]) for x in V]
        for v in range(1, 4):
            c0, cv = V[0][4][:3, 3], V[v][4][:3, 3]
            row = []
            for k, a in DIRS.items():
                if k in O[0] and k in O[v]:
                    est = O[0][k][0] - O[v][k][0]; true = (cv - c0) @ a
                    row.append(f'{k}:{100*(est-true):+.0f}cm(iqr {100*O[0][k][1]:.0f}/{100*O[v][k][1]:.0f})')
            print(scene, src, v, ' '.join(row))
