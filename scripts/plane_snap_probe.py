# Probe: does snapping the predicted depth of planar labels (wall / floor / ceiling) to RANSAC
# planes fitted in 3-D reduce the depth error on generated rooms?
# usage: plane_snap_probe.py DATASET PRED [oracle]   (PRED: `iternet predict --dataset DATASET
#   --split all --iterations 1 --semantic-strength 0 --no-label-crf --out PRED`, the cascade
#   depth with the labels of iteration 1; `oracle`: the true labels instead)
import sys, os, json, numpy as np
from PIL import Image
ds, pred = sys.argv[1], sys.argv[2]; oracle = len(sys.argv) > 3
rng = np.random.default_rng(0)
PLANAR = {1: 3, 2: 1, 22: 1}  # label -> max planes
def ransac(P, thr, iters=200):
    n = len(P); best = None; bc = 0
    for _ in range(iters):
        s = P[rng.choice(n, 3, replace=False)]
        nrm = np.cross(s[1]-s[0], s[2]-s[0]); l = np.linalg.norm(nrm)
        if l < 1e-9: continue
        nrm /= l; d = -nrm @ s[0]
        inl = np.abs(P @ nrm + d) < thr
        c = inl.sum()
        if c > bc: bc, best = c, inl
    if best is None: return None
    Q = P[best]; c = Q.mean(0); u, s, vt = np.linalg.svd(Q - c, full_matrices=False)
    nrm = vt[2]; d = -nrm @ c
    return nrm, d
tot = {'base': [], 'snap': [], 'med': []}; dl = {'base': [], 'snap': []}
for sc in sorted(os.listdir(f'{ds}/scenes')):
    for v in sorted(os.listdir(f'{ds}/scenes/{sc}/views')):
        vd = f'{ds}/scenes/{sc}/views/{v}'
        K = json.load(open(f'{vd}/camera.json'))['intrinsics']
        gt = np.array(Image.open(f'{vd}/depth.png')).astype(float) / 1000
        pd = np.array(Image.open(f'{pred}/{sc}/{v}.png')).astype(float) / 1000
        lab = np.array(Image.open(f'{vd}/label.png' if oracle else f'{pred}/{sc}/{v}_labels.png'))
        h, w = gt.shape
        u, vv = np.meshgrid(np.arange(w), np.arange(h))
        rx = (u - K['cx']) / K['fx']; ry = (vv - K['cy']) / K['fy']
        R = np.stack([rx, ry, np.ones_like(rx)], -1)
        out = pd.copy()
        for L, maxp in PLANAR.items():
            m = (lab == L) & (pd > 0)
            for _ in range(maxp):
                if m.sum() < 0.03 * h * w: break
                P = R[m] * pd[m][:, None]
                thr = 0.05 * np.median(pd[m])
                pl = ransac(P, thr)
                if pl is None: break
                nrm, d = pl
                dist = np.abs(R * pd[..., None] @ nrm + d)
                inl = m & (dist < thr)
                if inl.sum() < 0.03 * h * w: break
                t = -d / (R @ nrm)  # ray-plane depth
                ok = inl & (t > 0.1)
                out[ok] = t[ok]
                m = m & ~inl
        valid = gt > 0
        for key, arr in (('base', pd), ('snap', out)):
            e = np.abs(arr[valid] - gt[valid]) / gt[valid]
            tot[key].append(e.mean()); dl[key].append((np.maximum(arr[valid]/gt[valid], gt[valid]/arr[valid]) < 1.25).mean())
        s = np.median(gt[valid]) / np.median(pd[valid])
        tot['med'].append((np.abs(s*pd[valid]-gt[valid])/gt[valid]).mean())
for k in tot: print(k, 'rel %.4f' % np.mean(tot[k]), ('delta %.3f' % np.mean(dl[k])) if k in dl else '')
