"""Could a camera-height prior fix the predicted depth's scale?

usage: python3 scripts/height_scale_probe.py DATASET PREDICTIONS
  DATASET: a generated dataset (data/RW); PREDICTIONS: `iternet predict --out` of it.
Per view: the true scale ratio median(gt)/median(pred); the camera's height above a plane
fitted (least squares, trimmed) to the pixels predicted 'floor' in the predicted depth; and the
scale error left if that height were set to a 1.4 / 1.5 / 1.6 m prior."""
import sys, json, glob, numpy as np
from PIL import Image
data, pred = sys.argv[1], sys.argv[2]
rows = []
for cam in sorted(glob.glob(f"{data}/scenes/*/views/*/camera.json")):
    v = cam.split('/')[-2]; sc = cam.split('/')[-4]
    c = json.load(open(cam)); K = c['intrinsics']; T = np.array(c['T_world_from_camera'])
    gt = np.array(Image.open(cam.replace('camera.json', 'depth.png'))).astype(float) / 1000
    p = np.array(Image.open(f"{pred}/{sc}/{v}.png")).astype(float) / 1000
    lab = np.array(Image.open(f"{pred}/{sc}/{v}_labels.png"))
    if p.shape != gt.shape:
        continue
    m = (gt > 0) & (p > 0)
    s_true = np.median(gt[m]) / np.median(p[m])
    h, w = p.shape
    u, vv = np.meshgrid(np.arange(w), np.arange(h))
    f = (lab == 2) & (p > 0)
    if f.sum() < 200:
        continue
    X = np.stack([(u[f] - K['cx']) / K['fx'] * p[f], (vv[f] - K['cy']) / K['fy'] * p[f], p[f]], 1)
    # plane by least squares with one round of trimming
    for _ in range(3):
        c0 = X.mean(0); _, _, Vt = np.linalg.svd(X - c0, full_matrices=False); n = Vt[2]
        r = np.abs((X - c0) @ n); X = X[r < np.percentile(r, 80)]
    hp = abs(c0 @ n)
    ht = T[2, 3]
    rows.append((sc, v, s_true, hp, ht))
r = np.array([[a[2], a[3], a[4]] for a in rows])
s, hp, ht = r[:, 0], r[:, 1], r[:, 2]
print(f"{len(r)} views with floor; true heights {ht.min():.2f}-{ht.max():.2f}")
def spread(x): return np.exp(np.mean(np.abs(np.log(x))))
print("scale ratio of the prediction: mean |log| -> factor", round(spread(s), 3), " within 5%:", np.mean(np.abs(np.log(s)) < 0.05).round(2))
print("ratio h_true/h_pred (oracle height) vs s_true: corr", np.corrcoef(np.log(ht / hp), np.log(s))[0, 1].round(3))
for prior in [1.4, 1.5, 1.6]:
    s_prior = prior / hp  # the scale a height prior gives
    resid = s / s_prior
    print(f"prior {prior} m: residual scale factor", round(spread(resid), 3), " within 5%:", np.mean(np.abs(np.log(resid)) < 0.05).round(2))
for blend in [0.25, 0.5]:
    resid = s / (1.5 / hp) ** blend
    print(f"half-way blend {blend}: residual", round(spread(resid), 3))
