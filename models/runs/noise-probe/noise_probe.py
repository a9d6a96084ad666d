"""Which generator learns sigma=0.2 denoising fastest per CPU second (one thread)."""
import sys, time, json, random
import numpy as np, torch, torch.nn.functional as F
from crt_models.data import read_pairs, load_rgb, to_tensor
from crt_models.generator import get_config, build_generator, count_parameters
from crt_models.metrics import psnr
from pytorch_msssim import ssim

torch.set_num_threads(1); torch.manual_seed(0); random.seed(0)
name, minutes, crop = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
over = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
preset = over.pop("preset", "conv-small")
cfg = get_config(preset, mask_gate=True, **over)
g = build_generator(cfg)
tr = read_pairs("models/data/mt10near-120-gaussian-noise_0.2")
va = read_pairs("models/data/mt10near-120dev-gaussian-noise_0.2")[::10][:40]
def load(p):
    return to_tensor(load_rgb(p.corrupted)), to_tensor(load_rgb(p.clean))
cache = {}
def get(p):
    if p.corrupted not in cache: cache[p.corrupted] = load(p)
    return cache[p.corrupted]
vx = torch.stack([get(p)[0] for p in va]); vy = torch.stack([get(p)[1] for p in va])
opt = torch.optim.AdamW(g.parameters(), lr=6e-4, betas=(0.5, 0.999), weight_decay=0.01)
t0 = time.time(); step = 0
def val():
    g.eval()
    with torch.no_grad():
        out = torch.cat([g(vx[i:i+8]) for i in range(0, len(vx), 8)])
    g.train()
    return psnr(out, vy).mean().item()
print(name, count_parameters(g), "params; input", psnr(vx, vy).mean().item(), flush=True)
while time.time() - t0 < minutes * 60:
    xs, ys = [], []
    for p in random.sample(tr, 8):
        x, y = get(p)
        if crop:
            i, j = random.randrange(0, x.shape[1] - crop + 1, cfg.multiple if hasattr(cfg,'multiple') else 1), random.randrange(0, x.shape[2] - crop + 1)
            i -= i % 8; j -= j % 8
            x, y = x[:, i:i+crop, j:j+crop], y[:, i:i+crop, j:j+crop]
        xs.append(x); ys.append(y)
    x, y = torch.stack(xs), torch.stack(ys)
    out = g(x)
    loss = 10 * F.l1_loss(out, y) + (1 - ssim(out, y, data_range=1.0))
    opt.zero_grad(); loss.backward(); opt.step(); step += 1
    if step % 200 == 0:
        print(name, step, round(time.time() - t0), "s val", round(val(), 2), flush=True)
print(name, "final", step, "steps val", round(val(), 2), flush=True)
