"""Which generator learns sigma = 0.2 denoising fastest per CPU second (one thread).

    python models/runs/noise-probe/noise_probe.py NAME MINUTES CROP ['{"preset": ..., config overrides}']

Noise pairs alone, random crops, batch 8, 10·L1 + (1 − SSIM), no critic, AdamW 6e-4; PSNR on 40
dev frames every 200 steps. As run for README.md (the log: noise.log):

    noise_probe.py small 4 64 '{}'
    noise_probe.py fine2 4 64 '{"stem": 2, "width": 32, "enc_blocks": [1, 1], "middle_blocks": 2, "dec_blocks": [1, 1]}'
    noise_probe.py vit 4 64 '{"preset": "cpu-small"}'
"""

import json
import random
import sys
import time

import torch
import torch.nn.functional as F
from pytorch_msssim import ssim

from crt_models.data import load_rgb, read_pairs, to_tensor
from crt_models.generator import build_generator, count_parameters, get_config
from crt_models.metrics import psnr

TRAIN = "models/data/mt10near-120-gaussian-noise_0.2"
DEV = "models/data/mt10near-120dev-gaussian-noise_0.2"
BATCH = 8


def main(name: str, minutes: float, crop: int, overrides: dict) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    random.seed(0)
    cfg = get_config(overrides.pop("preset", "conv-small"), mask_gate=True, **overrides)
    generator = build_generator(cfg)
    cache: dict = {}

    def pair(p):
        if p.corrupted not in cache:
            cache[p.corrupted] = to_tensor(load_rgb(p.corrupted)), to_tensor(load_rgb(p.clean))
        return cache[p.corrupted]

    train = read_pairs(TRAIN)
    dev = [pair(p) for p in read_pairs(DEV)[::10][:40]]
    dev_in, dev_clean = torch.stack([x for x, _ in dev]), torch.stack([y for _, y in dev])

    def dev_psnr() -> float:
        generator.eval()
        with torch.no_grad():
            out = torch.cat([generator(dev_in[i:i + BATCH]) for i in range(0, len(dev_in), BATCH)])
        generator.train()
        return psnr(out, dev_clean).mean().item()

    opt = torch.optim.AdamW(generator.parameters(), lr=6e-4, betas=(0.5, 0.999), weight_decay=0.01)
    print(name, count_parameters(generator), "params; input", psnr(dev_in, dev_clean).mean().item(), flush=True)
    start, step = time.time(), 0
    while time.time() - start < minutes * 60:
        xs, ys = [], []
        for p in random.sample(train, BATCH):
            x, y = pair(p)
            # Crops on an 8-pixel grid: every generator here takes multiples of 8.
            top = random.randrange(0, x.shape[1] - crop + 1) // 8 * 8
            left = random.randrange(0, x.shape[2] - crop + 1) // 8 * 8
            xs.append(x[:, top:top + crop, left:left + crop])
            ys.append(y[:, top:top + crop, left:left + crop])
        x, y = torch.stack(xs), torch.stack(ys)
        out = generator(x)
        loss = 10 * F.l1_loss(out, y) + (1 - ssim(out, y, data_range=1.0))
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 200 == 0:
            print(name, step, round(time.time() - start), "s val", round(dev_psnr(), 2), flush=True)
    print(name, "final", step, "steps val", round(dev_psnr(), 2), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), json.loads(sys.argv[4]) if len(sys.argv) > 4 else {})
