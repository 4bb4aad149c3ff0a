"""The torch side of the MLPs (the only module of the project that imports torch).

Both networks are the paper's body: Linear(F, 64) → ReLU → Linear(64, 64) → ReLU → Linear(64, k).
Everything here is numpy in / numpy out for the callers. Call :func:`configure_torch` once in the
process (entry points do): it pins torch to one thread (determinism and the small-matrix speed).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .weights import MeanVarWeights

__all__ = ["configure_torch", "mlp_body", "numpy_init", "Adam", "MeanVarNet", "AdaptiveStdNet"]

HIDDEN = 64


def configure_torch() -> None:
    """Single-threaded torch (the agent's matrices are 300 × 64: threads only add jitter)."""
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def mlp_body(n_in: int, n_out: int, hidden: int = HIDDEN) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, n_out))


def numpy_init(net: nn.Sequential, rng: np.random.Generator, zero_last: bool = False) -> None:
    """He-uniform initialization drawn from a numpy Generator (seeded, platform independent)."""
    with torch.no_grad():
        lins = [m for m in net if isinstance(m, nn.Linear)]
        for i, lin in enumerate(lins):
            fan_in = lin.weight.shape[1]
            bound = np.sqrt(6.0 / fan_in) if i < len(lins) - 1 else np.sqrt(1.0 / fan_in)
            w = rng.uniform(-bound, bound, size=tuple(lin.weight.shape))
            if zero_last and i == len(lins) - 1:
                w = np.zeros_like(w)
            lin.weight.copy_(torch.from_numpy(w.astype(np.float32)))
            lin.bias.zero_()


class MeanVarNet:
    """MLP-MeanVar for inference: features (N, F) → (μ, σ²) in relative units."""

    def __init__(self, weights: MeanVarWeights):
        configure_torch()
        self.meta = dict(weights.meta)
        """What the weights file says of itself (training command, view, held-out figures)."""
        w0 = weights.layers["w0"]
        self.net = mlp_body(w0.shape[1], 2, w0.shape[0])
        lins = [m for m in self.net if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for i, lin in enumerate(lins):
                lin.weight.copy_(torch.from_numpy(weights.layers[f"w{i}"]))
                lin.bias.copy_(torch.from_numpy(weights.layers[f"b{i}"]))
        self.net.eval()
        self.scale = float(weights.out_scale)

    def predict(self, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            o = self.net(torch.from_numpy(np.ascontiguousarray(feats, np.float32))).numpy()
        mu = self.scale * o[:, 0].astype(float)
        var = self.scale ** 2 * np.exp(np.clip(o[:, 1].astype(float), -20.0, 20.0))
        return mu, var


class Adam:
    """Plain Adam (Kingma & Ba; β1 0.9, β2 0.999, ε 1e-8, no weight decay) on a parameter list.

    The same update as torch.optim.Adam's defaults, written out because importing
    torch.optim pulls in torch._dynamo (≈ 10 s per process) for nothing the agent needs."""

    def __init__(self, params, lr: float = 1e-3, betas=(0.9, 0.999), eps: float = 1e-8):
        self.params = list(params)
        self.lr, (self.b1, self.b2), self.eps = lr, betas, eps
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        self.t = 0

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        self.t += 1
        c1 = 1.0 - self.b1 ** self.t
        c2 = 1.0 - self.b2 ** self.t
        for p, m, v in zip(self.params, self.m, self.v):
            if p.grad is None:
                continue
            g = p.grad
            m.mul_(self.b1).add_(g, alpha=1.0 - self.b1)
            v.mul_(self.b2).addcmul_(g, g, value=1.0 - self.b2)
            p.addcdiv_(m, (v / c2).sqrt_().add_(self.eps), value=-self.lr / c1)


class AdaptiveStdNet:
    """MLP-AdaptiveStd: inputs (N, F + 1) → one output (Δσ_v in units of the growth step g),
    trained online with Adam on mean (out − target)²."""

    def __init__(self, n_in: int, seed: int | list, lr: float = 1e-3):
        configure_torch()
        self.net = mlp_body(n_in, 1)
        numpy_init(self.net, np.random.default_rng(seed), zero_last=True)
        self.opt = Adam(self.net.parameters(), lr=lr)

    def predict(self, x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.net(torch.from_numpy(np.ascontiguousarray(x, np.float32)))[:, 0].numpy().astype(float)

    def loss(self, x: np.ndarray, target: np.ndarray) -> float:
        with torch.no_grad():
            o = self.net(torch.from_numpy(np.ascontiguousarray(x, np.float32)))[:, 0]
            return float(((o - torch.from_numpy(target.astype(np.float32))) ** 2).mean())

    def train_step(self, x: np.ndarray, target: np.ndarray, iters: int = 1) -> float:
        """``iters`` Adam steps on the batch; returns the loss before the first step."""
        xt = torch.from_numpy(np.ascontiguousarray(x, np.float32))
        tt = torch.from_numpy(np.ascontiguousarray(target, np.float32))
        first = None
        for _ in range(iters):
            self.opt.zero_grad(set_to_none=True)
            loss = ((self.net(xt)[:, 0] - tt) ** 2).mean()
            loss.backward()
            self.opt.step()
            if first is None:
                first = float(loss.detach())
        return float(first)
