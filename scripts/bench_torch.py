#!/usr/bin/env python3
"""Training throughput of the `small` IterNet architecture in PyTorch (CPU), for comparison
with `iternet bench net --presets small` on the same machine (issue: networks, "Training
throughput ... side by side with a PyTorch CPU implementation").

The two sub-networks are re-implemented layer for layer from crates/iternet-net (preset
`small`: 96×128 inputs, the same widths, CRF window/dilation/iterations, BiLSTM context and
ASPP), trained with SGD (momentum 0.9) on random inputs of batch 8; the figure is the median
images/s of forward + backward + step, as in iternet_net::bench.

    python3 scripts/bench_torch.py [--threads 2] [--iters 5] [--batch 8]

Optional dependency: `pip install torch` (not needed by the build or the tests).
"""
import argparse, json, math, statistics, time

import torch
import torch.nn as nn
import torch.nn.functional as F

NUM_LABELS = 41
SMALL = dict(size=(96, 128), depth_widths=[16, 32, 48, 64, 64], depth_convs=[1, 1, 2, 2, 2],
             semantic_width=32, seg_widths=[16, 32, 48, 64, 64], seg_convs=[1, 1, 2, 2, 1],
             hha_widths=[16, 24, 32], lstm_hidden=16, fused=64, aspp=[1, 2, 3, 4],
             crf_iterations=4, crf_window=5, theta_alpha=8.0, theta_beta=10.0, theta_gamma=1.0)
DEPTH_OFFSET = 2.5


class ConvBnRelu(nn.Sequential):
    def __init__(self, cin, cout, dil=1):
        super().__init__(nn.Conv2d(cin, cout, 3, padding=dil, dilation=dil), nn.BatchNorm2d(cout), nn.ReLU())


def stage(cin, cout, n, dil=1):
    return nn.Sequential(*[ConvBnRelu(cin if i == 0 else cout, cout, dil) for i in range(max(n, 1))])


def spatial_kernel(theta_gamma):
    k = torch.tensor([[math.exp(-(dx * dx + dy * dy) / (2 * theta_gamma ** 2)) if (dx, dy) != (0, 0) else 0.0
                       for dx in range(-2, 3)] for dy in range(-2, 3)])
    return (k / k.sum()).view(1, 1, 5, 5)


class Guidance:
    """Bilateral weights of a guidance image (crates/iternet-net/src/crf.rs)."""

    def __init__(self, guide, labels, c):
        b, ch, h, w = guide.shape
        k, half = c["crf_window"], c["crf_window"] // 2
        d = max(1, round(1.5 * c["theta_alpha"] / half))
        self.k, self.d, self.pad = k, d, half * d
        sp = torch.tensor([0.0 if (dx, dy) == (0, 0) else math.exp(-((dx * dx + dy * dy) * d * d) / (2 * c["theta_alpha"] ** 2))
                           for dy in range(-half, half + 1) for dx in range(-half, half + 1)])
        sp = (sp / sp.sum()).view(1, k * k, 1)
        inside = F.unfold(torch.ones(1, 1, h, w), k, dilation=d, padding=self.pad)
        unf = F.unfold(guide, k, dilation=d, padding=self.pad).view(b, ch, k * k, h * w)
        diff = unf - guide.view(b, ch, 1, h * w)
        if labels:
            same = (diff.abs() < 0.5).float().view(b, k * k, h * w)
            rng = same * (1 - math.exp(-1)) + math.exp(-1)
        else:
            rng = torch.exp(-(diff ** 2).sum(1) / (2 * c["theta_beta"] ** 2))
        self.weights = (rng * sp * inside).detach()
        self.bnorm = self.weights.sum(1).view(b, 1, h, w)
        self.kern = spatial_kernel(c["theta_gamma"])
        self.snorm = F.conv2d(torch.ones(1, 1, h, w), self.kern, padding=2)

    def bilateral(self, x):
        b, _, h, w = x.shape
        return (F.unfold(x, self.k, dilation=self.d, padding=self.pad) * self.weights).sum(1).view(b, 1, h, w)


class Crf(nn.Module):
    def __init__(self, iters):
        super().__init__()
        self.ws, self.wb, self.iters = nn.Parameter(torch.tensor([3.0])), nn.Parameter(torch.tensor([5.0])), iters

    def forward(self, init, obs, g):
        ws, wb = 2 * F.relu(self.ws), 2 * F.relu(self.wb)
        den = 1 + ws * g.snorm + wb * g.bnorm
        h = init
        for _ in range(self.iters):
            h = (obs + ws * F.conv2d(h, g.kern, padding=2) + wb * g.bilateral(h)) / den
        return h


class DepthNet(nn.Module):
    def __init__(self, c):
        super().__init__()
        w = c["depth_widths"]
        self.c = c
        self.enc = nn.ModuleList([stage(3 if s == 0 else w[s - 1], w[s], c["depth_convs"][s]) for s in range(5)])
        self.dec = nn.ModuleList([stage(w[s], w[max(s - 1, 0)], 1) for s in range(5)])
        self.sides = nn.ModuleList([nn.Conv2d(w[max(s - 1, 0)], 1, 1) for s in range(5)])
        self.crfs = nn.ModuleList([Crf(c["crf_iterations"]) for _ in range(4)])
        self.embed = nn.Conv2d(NUM_LABELS, 8, 1)
        self.sem_conv = nn.Conv2d(8, c["semantic_width"], 7, padding=3)
        self.sem_head = nn.Conv2d(c["semantic_width"], 1, 1)
        self.crf5 = Crf(c["crf_iterations"])

    def forward(self, rgb, colour, labels):
        h, w = rgb.shape[-2:]
        x, pools = rgb, []
        for st in self.enc:
            x = st(x)
            size = x.shape[-2:]
            x, idx = F.max_pool2d(x, 2, return_indices=True)
            pools.append((idx, size))
        sides = []
        for s in reversed(range(5)):
            idx, size = pools[s]
            x = self.dec[s](F.max_unpool2d(x, idx, 2, output_size=size))
            sides.append(F.interpolate(self.sides[s](x) + DEPTH_OFFSET, size=(h, w), mode="bilinear", align_corners=True))
        g = Guidance(colour, False, self.c)
        p = sides[0]
        for crf, side in zip(self.crfs, sides[1:]):
            p = crf(p, side, g)
        onehot = F.one_hot(labels, NUM_LABELS).permute(0, 3, 1, 2).float()
        sem = self.sem_head(F.relu(self.sem_conv(self.embed(onehot)))) + DEPTH_OFFSET
        gl = Guidance(labels.float().unsqueeze(1), True, self.c)
        return self.crf5(p, sem, gl)


class SegNet(nn.Module):
    def __init__(self, c):
        super().__init__()
        w, dil = c["seg_widths"], [1, 1, 1, 2, 4]
        self.st = nn.ModuleList([stage(3 if s == 0 else w[s - 1], w[s], c["seg_convs"][s], dil[s]) for s in range(5)])
        f, hw, hid = c["fused"], c["hha_widths"], c["lstm_hidden"]
        self.project = nn.Conv2d(w[1] + w[2] + w[4], f, 1)
        self.hha = nn.ModuleList([nn.Conv2d(3, hw[0], 3, padding=1), nn.Conv2d(hw[0], hw[1], 3, padding=1), nn.Conv2d(hw[1], hw[2], 3, padding=1)])
        lstm = lambda d: nn.LSTM(d, hid, batch_first=True, bidirectional=True)
        self.rgb_rows, self.rgb_cols, self.hha_rows, self.hha_cols = lstm(f), lstm(f), lstm(hw[2]), lstm(hw[2])
        self.fuse = nn.Conv2d(f + hw[2] + 8 * hid, f, 1)
        self.aspp = nn.ModuleList([nn.Conv2d(f, NUM_LABELS, 3, padding=r, dilation=r) for r in c["aspp"]])

    @staticmethod
    def scan(lstm, x, vertical):
        b, c, h, w = x.shape
        if vertical:
            out, _ = lstm(x.permute(0, 3, 2, 1).reshape(b * w, h, c))
            return out.reshape(b, w, h, -1).permute(0, 3, 2, 1)
        out, _ = lstm(x.permute(0, 2, 3, 1).reshape(b * h, w, c))
        return out.reshape(b, h, w, -1).permute(0, 3, 1, 2)

    def forward(self, rgb, hha):
        h, w = rgb.shape[-2:]
        f1 = F.max_pool2d(self.st[0](rgb), 2)
        f2 = F.max_pool2d(self.st[1](f1), 2)
        f3 = F.max_pool2d(self.st[2](f2), 2)
        f5 = self.st[4](self.st[3](f3))
        r = F.relu(self.project(torch.cat([F.max_pool2d(f2, 2), f3, f5], 1)))
        x = hha
        for conv in self.hha:
            x = F.max_pool2d(F.relu(conv(x)), 2)
        ctx = [r, x, self.scan(self.rgb_rows, r, False), self.scan(self.rgb_cols, r, True),
               self.scan(self.hha_rows, x, False), self.scan(self.hha_cols, x, True)]
        fused = F.relu(self.fuse(torch.cat(ctx, 1)))
        scores = sum(head(fused) for head in self.aspp)
        return F.interpolate(scores, size=(h, w), mode="bilinear", align_corners=True)


def images_per_s(model, step, batch, iters):
    opt = torch.optim.SGD(model.parameters(), lr=1e-4, momentum=0.9)
    times = []
    for i in range(iters + 1):
        t = time.perf_counter()
        opt.zero_grad()
        step().backward()
        opt.step()
        if i > 0:
            times.append(time.perf_counter() - t)
    return batch / statistics.median(times)


# The `small` SegNet's 3×3 conv + BN + ReLU layer shapes (c_in, c_out, H, W, dilation), as
# iternet_net::bench::SEG_LAYER_SHAPES; the first takes the image (no input gradient).
SEG_LAYER_SHAPES = [(3, 16, 96, 128, 1), (16, 32, 48, 64, 1), (32, 48, 24, 32, 1),
                    (48, 48, 24, 32, 1), (48, 64, 12, 16, 2), (64, 64, 12, 16, 4)]


def median_ms(f, iters):
    times = []
    for i in range(iters + 1):
        t = time.perf_counter()
        f()
        if i > 0:
            times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def profile_seg(c, b, iters):
    """What `iternet bench net --layers` prints: the SegNet step split, then each layer."""
    h, w = c["size"]
    sn = SegNet(c).train()
    opt = torch.optim.SGD(sn.parameters(), lr=1e-4, momentum=0.9)
    rgb, colour = torch.randn(b, 3, h, w), torch.rand(b, 3, h, w) * 255
    labels = torch.randint(0, NUM_LABELS, (b, h, w))
    fwd, bwd, step = [], [], []
    for i in range(iters + 1):
        t = time.perf_counter()
        opt.zero_grad()
        loss = F.cross_entropy(sn(rgb, colour), labels, ignore_index=0)
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        opt.step()
        if i > 0:
            fwd.append((t1 - t) * 1e3); bwd.append((t2 - t1) * 1e3); step.append((time.perf_counter() - t) * 1e3)
    r = dict(batch=b, step_forward_ms=statistics.median(fwd), step_backward_ms=statistics.median(bwd),
             step_ms=statistics.median(step), layers=[])
    print(f"small SegNet training step, batch {b}: {r['step_ms']:.1f} ms (forward {r['step_forward_ms']:.1f}, backward {r['step_backward_ms']:.1f})")
    for cin, cout, lh, lw, dil in SEG_LAYER_SHAPES:
        layer = ConvBnRelu(cin, cout, dil).train()
        x = torch.randn(b, cin, lh, lw, requires_grad=cin != 3)

        def fb():
            layer.zero_grad()
            layer(x).sum().backward()
        ms, forward_ms = median_ms(fb, iters), median_ms(lambda: layer(x).sum().item(), iters)
        name = f"{cin}->{cout} @{lh}x{lw} dil {dil}"
        r["layers"].append(dict(layer=name, ms=ms, forward_ms=forward_ms))
        print(f"  conv + BN + ReLU {name:<22} {ms:>6.2f} ms (forward {forward_ms:.2f})")
    return r


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--json")
    ap.add_argument("--layers", action="store_true",
                    help="the SegNet step split into forward / backward and its conv layers one by one")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(1)
    c, b = SMALL, a.batch
    if a.layers:
        r = profile_seg(c, b, a.iters)
        if a.json:
            with open(a.json, "w") as f:
                json.dump(r, f, indent=2)
        return
    h, w = c["size"]
    rgb, colour = torch.randn(b, 3, h, w), torch.rand(b, 3, h, w) * 255
    depth = torch.rand(b, 1, h, w) * 5.5 + 0.5
    labels = torch.randint(0, NUM_LABELS, (b, h, w))
    dn, sn = DepthNet(c).train(), SegNet(c).train()
    params = sum(p.numel() for p in dn.parameters()) + sum(p.numel() for p in sn.parameters())
    d = images_per_s(dn, lambda: (dn(rgb, colour, labels) - depth).abs().mean(), b, a.iters)
    s = images_per_s(sn, lambda: F.cross_entropy(sn(rgb, colour), labels, ignore_index=0), b, a.iters)
    r = dict(framework=f"pytorch {torch.__version__}", threads=a.threads, parameters=params, batch=b,
             depth_train_images_per_s=d, seg_train_images_per_s=s)
    print(json.dumps(r, indent=2))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(r, f, indent=2)


if __name__ == "__main__":
    main()
