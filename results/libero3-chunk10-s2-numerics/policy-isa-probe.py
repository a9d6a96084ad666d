"""One input, the third LIBERO policy's action chunk, and a hash of it: run under different CPU
instruction-set caps (ONEDNN_MAX_CPU_ISA for oneDNN's convolutions, ATEN_CPU_CAPABILITY for
PyTorch's vector kernels) it shows whether the policy's arithmetic depends on the ISA.

    for env in "" ONEDNN_MAX_CPU_ISA=AVX ATEN_CPU_CAPABILITY=default; do
        env $env .venv/bin/python results/libero3-chunk10-s2-numerics/policy-isa-probe.py; done
"""

import hashlib

import torch

from crt_bridge.vla.pixel_mt_policy import CrtPixelMtPolicy

policy = CrtPixelMtPolicy.from_pretrained("sim-bridge/checkpoints/libero10-3task-chunk10-s2").eval()
generator = torch.Generator().manual_seed(0)
batch = {"observation.images.agentview": torch.rand(1, 3, 128, 128, generator=generator),
         "observation.images.wrist": torch.rand(1, 3, 128, 128, generator=generator),
         "observation.state": torch.rand(1, 8, generator=generator),
         "task": ["put both the alphabet soup and the cream cheese box in the basket"]}
with torch.no_grad():
    chunk = policy.predict_action_chunk(batch)
digest = hashlib.sha256(chunk.numpy().tobytes()).hexdigest()[:12]
print(torch.backends.cpu.get_cpu_capability(), digest, chunk.flatten()[:3].tolist())
