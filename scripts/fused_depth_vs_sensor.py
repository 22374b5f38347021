#!/usr/bin/env python3
"""Depth of a reconstruction of Redwood photos against the sensor (README "Placing views").

Each view's points of the fused cloud (scene.ply, `view` property) are moved into that view's
camera by poses.json, projected, and compared with the Redwood sensor depth of the same frame
after median scaling (the model's metric scale is issue #11's matter): mean relative error and
delta<1.25 per view.

    iternet reconstruct .../redwood/color/00000.jpg .../00002.jpg .../00004.jpg \
        --intrinsics 525,525,319.5,239.5 --out rw [--no-stereo]
    python3 scripts/fused_depth_vs_sensor.py rw 00000,00002,00004

Needs numpy and pillow.
"""
import json, sys, numpy as np
from PIL import Image
out=sys.argv[1]; frames=sys.argv[2].split(',')
import os
from plyio import read_ply
D=os.path.join(os.environ.get('ITERNET_SHARED_DATA', os.path.join(os.path.dirname(__file__), '..', '..', 'shared', 'data')), 'rgbd-frames', 'redwood')
pts=read_ply(f'{out}/scene.ply')
poses=[np.array(p['T_first_from_view']) for p in json.load(open(f'{out}/poses.json'))]
K=np.array([[525,0,319.5],[0,525,239.5],[0,0,1.0]])
rels=[];
for v,fr in enumerate(frames):
    sel=pts['view']==v
    X=np.stack([pts['x'][sel],pts['y'][sel],pts['z'][sel],np.ones(sel.sum())])
    C=(np.linalg.inv(poses[v])@X)[:3]
    u=np.round(K[0,0]*C[0]/C[2]+K[0,2]).astype(int); w=np.round(K[1,1]*C[1]/C[2]+K[1,2]).astype(int)
    ok=(C[2]>0)&(u>=0)&(u<640)&(w>=0)&(w<480)
    gt=np.array(Image.open(f'{D}/depth/{fr}.png')).astype(float)/1000
    g=gt[w[ok],u[ok]]; z=C[2][ok]; m=g>0; g=g[m]; z=z[m]
    s=np.median(g)/np.median(z)
    rel=np.abs(s*z-g)/g
    print(f'view {v} ({fr}): {len(z)} points, scale ratio {s:.3f}, median-scaled rel {rel.mean():.4f}, delta<1.25 {np.mean(np.maximum(s*z/g,g/(s*z))<1.25):.3f}')
    rels.append(rel.mean())
print('mean median-scaled rel %.4f'%np.mean(rels))
