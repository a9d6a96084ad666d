"""A loss that knows what the policy needs (ours, not the paper's): how far the restored frame
moves a frozen policy's action from the one it takes on the clean frame.

    L_policy = mean |a(G(x')) - a(x)|  /  mean |a(x)|          (per batch; a(x) without gradient)

``a`` is the policy's first action on a frame through its own pre- and post-processors, as in
:mod:`crt_models.fidelity` (the yardstick this loss trains on), but batched and differentiable in
the image: the frame goes to the policy's image feature as a tensor (LIBERO's mirror and a
bilinear resize to the feature's size done in torch), while the state and instruction of each
frame come from its paired set's clean index, as numbers. The policy is frozen and in eval mode
(no augmentation); only the generator learns from it. Whole frames only: a policy does not act on
a crop.
"""

from __future__ import annotations

import inspect

import numpy as np
import torch
import torch.nn.functional as F

from .data import Pair
from .fidelity import PolicyProbe


class PolicyLoss:
    def __init__(self, probe: PolicyProbe):
        self.probe = probe
        self.loaded = probe.actor.loaded
        features = self.loaded.feature_map.image_features
        if len(features) != 1:
            raise ValueError(f"the policy loss restores one camera at a time; {probe.path} reads "
                             f"{len(features)} image features ({', '.join(features)})")
        self.feature, self.shape = next(iter(features.items()))
        for p in self.loaded.policy.parameters():
            p.requires_grad_(False)
        self.loaded.policy.eval()

    def actions(self, images: torch.Tensor, pairs: list[Pair]) -> torch.Tensor:
        """The policy's first action on each of ``images`` ([B,3,H,W] in [0,1]) standing in for the
        frames of ``pairs``; differentiable in ``images``."""
        from crt_bridge.vla.features import mirrored_for_policy

        loaded = self.loaded
        states, tasks = [], []
        for pair in pairs:
            state, instruction = self.probe.context(pair)
            # The feature map's own checks and state mapping, on a placeholder image.
            blank = np.zeros((2, 2, 3), dtype=np.uint8)
            observation = loaded.feature_map.observation(pair.task, {pair.camera: blank}, state, instruction)
            states.append(observation.get("observation.state"))
            tasks.append(observation["task"])
        mirrored = torch.tensor([mirrored_for_policy(pair.task) for pair in pairs])
        if mirrored.any():  # as crt-vla's policy_view: LIBERO mirrored in W
            images = torch.where(mirrored[:, None, None, None], images.flip(-1), images)
        if tuple(images.shape[-2:]) != tuple(self.shape[-2:]):
            images = F.interpolate(images, size=tuple(self.shape[-2:]), mode="bilinear", align_corners=False)
        batch = {self.feature: images, "task": tasks}
        if states[0] is not None:
            batch["observation.state"] = torch.from_numpy(np.stack(states))
        loaded.policy.reset()
        for pipeline in (loaded.preprocessor, loaded.postprocessor):
            pipeline.reset()
        processed = loaded.preprocessor(batch)
        # LeRobot's policies wrap `predict_action_chunk` in @torch.no_grad() (inference only); the
        # function underneath is the same computation with the graph kept.
        predict = inspect.unwrap(type(loaded.policy).predict_action_chunk)
        chunk = predict(loaded.policy, processed)
        return loaded.postprocessor(chunk[:, 0])

    def __call__(self, restored: torch.Tensor, clean: torch.Tensor, pairs: list[Pair]) -> torch.Tensor:
        with torch.no_grad():
            target = self.actions(clean, pairs)
        moved = self.actions(restored, pairs)
        return (moved - target).abs().mean() / (target.abs().mean() + 1e-3)
