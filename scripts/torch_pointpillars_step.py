#!/usr/bin/env python3
"""PyTorch reference timing of one PointPillars train step (pillar features + forward + backward + Adam step) with
the same sizes as vfield-detect's profiles, for the burn-vs-PyTorch ratio in docs/BENCHMARKS.md.

The network is written out here (no OpenPCDet install): PFN (linear 9 -> C, BN, ReLU, max over points), scatter into
the BEV canvas, the BaseBEVBackbone (strided conv blocks, transposed-conv upsampling, concat), the SSD head
(class / box / direction 1x1 convs), sigmoid focal loss on all anchors, smooth-L1 with the sine difference and the
direction cross-entropy on a fixed set of positives. Pillars, points per pillar and positives are given on the
command line so that they match the Rust benchmark frame (`cargo bench -p vfield-detect --bench train_step` prints
them).

`--mode field` times one 3D-VField learning step instead (vfield-core's `field_step`): the network frozen
(inference batch norm, no weight gradients), `--field-points` points of the cars displaced by G fields of R vectors
through k = 2 weighted neighbours, rotated to the sensor frame and projected on their rays, the loss
`sum IoU * softplus(logit)` over the positives, back-propagation to the fields only, Adam (lr 0.05) and the L-inf
projection.

Usage (creates target/py-venv-torch and pip-installs torch there on first run):
    python3 scripts/torch_pointpillars_step.py --profile small --pillars 6000 --threads 2
    python3 scripts/torch_pointpillars_step.py --profile small --pillars 6000 --threads 2 --mode field
"""
import argparse
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.join(ROOT, "target", "py-venv-torch")

PROFILES = {
    # range_m, pillar_m, max_points, pfn, convs_per_block, strides, channels, upsample_strides, upsample_channels
    "kitti": dict(range_m=[0.0, -39.68, -3.0, 69.12, 39.68, 1.0], pillar_m=0.16, max_points=32, pfn=64,
                  convs=[4, 6, 6], strides=[2, 2, 2], channels=[64, 128, 256], up_strides=[1, 2, 4],
                  up_channels=[128, 128, 128]),
    "small": dict(range_m=[0.0, -25.6, -3.0, 51.2, 25.6, 1.0], pillar_m=0.32, max_points=20, pfn=32,
                  convs=[2, 3, 3], strides=[2, 2, 2], channels=[32, 64, 128], up_strides=[1, 2, 4],
                  up_channels=[64, 64, 64]),
    "tiny": dict(range_m=[0.0, -12.8, -3.0, 25.6, 12.8, 1.0], pillar_m=0.4, max_points=16, pfn=16,
                 convs=[1, 1, 1], strides=[2, 2, 2], channels=[16, 32, 32], up_strides=[1, 2, 4],
                 up_channels=[32, 32, 32]),
}


def ensure_venv():
    """Re-executes this script inside target/py-venv-torch, creating it and installing torch when missing."""
    py = os.path.join(VENV, "bin", "python")
    if os.path.abspath(sys.prefix) == os.path.abspath(VENV):
        return
    if not os.path.exists(py):
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
        subprocess.check_call([py, "-m", "pip", "install", "--upgrade", "pip"])
    try:
        subprocess.check_call([py, "-c", "import torch"], stderr=subprocess.DEVNULL)
    except subprocess.CalledProcessError:
        subprocess.check_call([py, "-m", "pip", "install", "torch"])
    os.execv(py, [py] + sys.argv)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="small", choices=sorted(PROFILES))
    ap.add_argument("--pillars", type=int, default=6000, help="non-empty pillars in the frame")
    ap.add_argument("--points", type=int, default=0, help="mean points per pillar (default: half the maximum)")
    ap.add_argument("--positives", type=int, default=60)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--pfn", choices=["padded", "compact"], default="padded",
                    help="padded: OpenPCDet's [P, M, 9] PFN; compact: the PFN on the real points only, with the "
                         "padded slots counted in the batch-norm statistics and the pillar maximum (vfield-detect's "
                         "equivalent form, pfn.rs forward_compact)")
    ap.add_argument("--mode", choices=["train", "field"], default="train",
                    help="train: the detector's train step; field: one field-learning step against the frozen network")
    ap.add_argument("--field-points", type=int, default=6000, help="points inside the deformed cars (field mode)")
    ap.add_argument("--groups", type=int, default=12, help="fields (G) in the step (field mode)")
    args = ap.parse_args()
    ensure_venv()

    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    p = PROFILES[args.profile]
    nx = round((p["range_m"][3] - p["range_m"][0]) / p["pillar_m"])
    ny = round((p["range_m"][4] - p["range_m"][1]) / p["pillar_m"])
    m = p["max_points"]

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.pfn = nn.Linear(9, p["pfn"], bias=False)
            self.pfn_bn = nn.BatchNorm1d(p["pfn"], eps=1e-3, momentum=0.01)
            blocks, deblocks = [], []
            cin = p["pfn"]
            for i, c in enumerate(p["channels"]):
                layers = [nn.ZeroPad2d(1), nn.Conv2d(cin, c, 3, stride=p["strides"][i], bias=False),
                          nn.BatchNorm2d(c, eps=1e-3, momentum=0.01), nn.ReLU()]
                for _ in range(p["convs"][i] - 1):
                    layers += [nn.Conv2d(c, c, 3, padding=1, bias=False), nn.BatchNorm2d(c, eps=1e-3, momentum=0.01),
                               nn.ReLU()]
                blocks.append(nn.Sequential(*layers))
                s = p["up_strides"][i]
                deblocks.append(nn.Sequential(nn.ConvTranspose2d(c, p["up_channels"][i], s, stride=s, bias=False),
                                              nn.BatchNorm2d(p["up_channels"][i], eps=1e-3, momentum=0.01), nn.ReLU()))
                cin = c
            self.blocks = nn.ModuleList(blocks)
            self.deblocks = nn.ModuleList(deblocks)
            ch = sum(p["up_channels"])
            self.cls = nn.Conv2d(ch, 2, 1)
            self.box = nn.Conv2d(ch, 14, 1)
            self.dir = nn.Conv2d(ch, 4, 1)

        def compact_pfn(self, f, P):
            # Linear on the real points; batch-norm statistics over all P * m slots (padded ones are zero rows);
            # ReLU; maximum over each pillar's points and, where the pillar has padded slots, relu(BN(0)).
            y = self.pfn(f)
            S = float(P * m)
            mu = y.sum(0) / S
            var = (((y - mu) ** 2).sum(0) + (S - y.shape[0]) * mu ** 2) / S
            scale = self.pfn_bn.weight / torch.sqrt(var + self.pfn_bn.eps)
            a = F.relu((y - mu) * scale + self.pfn_bn.bias)
            pad = F.relu(self.pfn_bn.bias - mu * scale)
            init = torch.where(has_pad[:, None], pad.expand(P, -1), torch.full_like(pad, float("-inf")).expand(P, -1))
            idx = pillar_of[:, None].expand(-1, a.shape[1])
            return init.scatter_reduce(0, idx, a, reduce="amax", include_self=True)

        def forward(self, points, slots, mask, counts, centers, cells):
            # The same 9 features as vfield-detect's pfn::decorate, gathered from the point tensor.
            g = points[slots].view(-1, m, 4) * mask
            xyz = g[..., :3]
            mean = xyz.sum(1, keepdim=True) / counts
            f = torch.cat([g, xyz - mean, xyz[..., :2] - centers], dim=2) * mask
            P = f.shape[0]
            if args.pfn == "compact":
                x = self.compact_pfn(f.view(P * m, 9)[real_rows], P)
            else:
                x = F.relu(self.pfn_bn(self.pfn(f.view(P * m, 9)))).view(P, m, -1).max(dim=1)[0]
            canvas = torch.zeros(ny * nx, x.shape[1])
            canvas = canvas.index_add(0, cells, x)
            x = canvas.view(1, ny, nx, -1).permute(0, 3, 1, 2)
            ups = []
            for b, d in zip(self.blocks, self.deblocks):
                x = b(x)
                ups.append(d(x))
            x = torch.cat(ups, dim=1)
            cls = self.cls(x).permute(0, 2, 3, 1).reshape(1, -1, 1)
            box = self.box(x).permute(0, 2, 3, 1).reshape(1, -1, 7)
            dr = self.dir(x).permute(0, 2, 3, 1).reshape(1, -1, 2)
            return cls, box, dr

    net = Net()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, betas=(0.9, 0.99), weight_decay=0.01)
    P = min(args.pillars, nx * ny)
    per = args.points or m // 2
    n_points = P * per
    points = torch.randn(n_points + 1, 4)
    points[-1] = 0
    slot_list, mask_list = [], []
    for i in range(P):
        for k in range(m):
            if k < per:
                slot_list.append(i * per + k)
                mask_list.append(1.0)
            else:
                slot_list.append(n_points)
                mask_list.append(0.0)
    slots = torch.tensor(slot_list)
    real_rows = torch.tensor([i for i, v in enumerate(mask_list) if v > 0])
    pillar_of = real_rows // m
    has_pad = torch.full((P,), per < m)
    mask = torch.tensor(mask_list).view(P, m, 1)
    counts = torch.full((P, 1, 1), float(per))
    centers = torch.randn(P, 1, 2)
    cells = torch.randperm(nx * ny)[:P]
    fx, fy = nx // (p["strides"][0] // p["up_strides"][0]), ny // (p["strides"][0] // p["up_strides"][0])
    anchors = fx * fy * 2
    cls_t = torch.zeros(1, anchors, 1)
    pos = torch.randperm(anchors)[: args.positives]
    cls_t[0, pos, 0] = 1.0
    reg_t = torch.randn(args.positives, 7) * 0.1
    dir_t = torch.randint(0, 2, (args.positives,))

    def step():
        disp = torch.zeros(n_points + 1, 4, requires_grad=False)
        cls, box, dr = net(points + disp, slots, mask, counts, centers, cells)
        pr = torch.sigmoid(cls)
        pt = cls_t * (1 - pr) + (1 - cls_t) * pr
        w = cls_t * 0.25 + (1 - cls_t) * 0.75
        bce = torch.clamp(cls, min=0) - cls * cls_t + torch.log1p(torch.exp(-torch.abs(cls)))
        l_cls = (w * pt.pow(2) * bce).sum() / args.positives
        b = box[0, pos]
        p6 = torch.sin(b[:, 6:7]) * torch.cos(reg_t[:, 6:7])
        t6 = torch.cos(b[:, 6:7]) * torch.sin(reg_t[:, 6:7])
        d = torch.cat([b[:, :6] - reg_t[:, :6], p6 - t6], 1).abs()
        beta = 1.0 / 9.0
        l_loc = torch.where(d < beta, 0.5 * d * d / beta, d - 0.5 * beta).sum() / args.positives * 2.0
        l_dir = F.cross_entropy(dr[0, pos], dir_t, reduction="sum") / args.positives * 0.2
        loss = l_cls + l_loc + l_dir
        opt.zero_grad()
        loss.backward()
        opt.step()
        return float(loss)

    # Field mode: G fields of R = 1656 vectors; each car point reads k = 2 roots of its group's field.
    R, K = 1656, 2
    fp = min(args.field_points, n_points)
    field = (torch.rand(args.groups * R, 3) * 0.02 - 0.01).requires_grad_(True)
    fopt = torch.optim.Adam([field], lr=0.05)
    f_idx = torch.randperm(n_points)[:fp]
    f_nb = torch.randint(0, args.groups * R, (fp, K))
    f_w = torch.rand(fp, K)
    f_w = f_w / f_w.sum(1, keepdim=True)
    f_yaw = torch.rand(fp) * 6.28
    f_cos, f_sin = torch.cos(f_yaw), torch.sin(f_yaw)
    f_ray = F.normalize(torch.randn(fp, 3), dim=1)
    f_iou = torch.rand(args.positives)

    def field_step():
        a = (f_w[:, :, None] * field[f_nb]).sum(1)
        m0 = torch.stack([f_cos * a[:, 0] - f_sin * a[:, 1], f_sin * a[:, 0] + f_cos * a[:, 1], a[:, 2]], 1)
        mv = (m0 * f_ray).sum(1, keepdim=True) * f_ray
        disp = torch.zeros(n_points + 1, 4).index_put((f_idx, torch.zeros_like(f_idx)), mv[:, 0])
        disp = disp.index_put((f_idx, torch.ones_like(f_idx)), mv[:, 1])
        disp = disp.index_put((f_idx, torch.full_like(f_idx, 2)), mv[:, 2])
        cls, _, _ = net(points + disp, slots, mask, counts, centers, cells)
        loss = (F.softplus(cls[0, pos, 0]) * f_iou).sum()
        fopt.zero_grad()
        loss.backward()
        fopt.step()
        with torch.no_grad():
            field.clamp_(-0.3, 0.3)
        return float(loss)

    if args.mode == "field":
        net.eval()
        for q in net.parameters():
            q.requires_grad_(False)
        step = field_step  # noqa: F811

    for _ in range(args.warmup):
        step()
    times = []
    for _ in range(args.iters):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    times.sort()
    med = times[len(times) // 2]
    what = "train step" if args.mode == "train" else f"field step ({args.groups} fields, {fp} deformed points)"
    print(f"torch {torch.__version__} profile {args.profile} ({args.pfn} PFN): canvas {nx}x{ny}, {P} pillars x {m} slots, "
          f"{anchors} anchors, {args.threads} threads: {what} median {med * 1e3:.1f} ms "
          f"(min {times[0] * 1e3:.1f}, max {times[-1] * 1e3:.1f}) over {args.iters}")


if __name__ == "__main__":
    main()
