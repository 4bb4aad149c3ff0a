"""Which estimator the agent flies with.

- ``--estimator samples`` (the paper's sample map): MLP-MeanVar + MLP-AdaptiveStd (d2oc-ai), or
  the empirical statistics with ``--no-ai`` (d2oc).
- ``--estimator kernel`` (the kernel map; its policy, ``onboard.kernel_policy``, keeps its own
  statistics): MLP-AdaptiveStd on the drive's points (d2oc-ai-kernel, :func:`kernel_virtual`;
  MLP-MeanVar trained on those points, as the blend's prior value, is the switch
  :data:`KERNEL_MEANVAR`, off), or no MLP with ``--no-ai`` (d2oc-kernel).
"""
from __future__ import annotations

import logging
from pathlib import Path

from comms.argtypes import DEFAULT_ESTIMATOR

from .core import EmpiricalEstimator, Estimator

__all__ = ["make_estimator", "kernel_virtual", "unused_kernel_weights", "KERNEL_SIGMA_MAX", "KERNEL_GROWTH_PER_STEP",
           "KERNEL_MEANVAR"]

from .errors import AgentConfigError

log = logging.getLogger(__name__)


KERNEL_SIGMA_MAX = 1.0
"""MLP-AdaptiveStd on the kernel drive works in units of its bound: σ_v ∈ [0, 1] is a share of
σ_max, and the drive turns it into its own units (``KernelConfig.virtual_peak_ratio`` × the map's
peak), so the same network serves a field of any strength."""
KERNEL_GROWTH_PER_STEP = 0.4 / 80.0
"""g in those units: the sample map's growth 0.4 per step over its σ_max = 80 (the same time to
saturate)."""


KERNEL_MEANVAR = False
"""Whether d2oc-ai-kernel flies MLP-MeanVar (the kernel-view weights) as the blend's prior value of
unread points' cells. Off: on tuning seeds 100-101 (six fields) it beat AdaptiveStd alone on 8 of
12 missions (mean team-map W2 3.06 against 3.43 m), but the gain came from the two fields of
largest spread, and report seeds 0-4 gave 3.46 against 3.18 m (docs/COMPARISON.md, "Session 10").
The sample-map weights had lost there on 7 of 10 (session 8)."""


def kernel_virtual(seed: int, sysid: int, adaptive_options: dict | None = None,
                   weights: Path | None = None, meanvar: bool = KERNEL_MEANVAR):
    """The MLPs of the kernel drive (``d2oc-ai-kernel``): MLP-AdaptiveStd (torch generator seeded
    from [seed, 7, sysid] as the sample map's; ``adaptive_options`` override
    ``onboard.mlp.AdaptiveStdConfig`` fields, defaults σ_max and g in units of the bound) and,
    with ``meanvar`` (:data:`KERNEL_MEANVAR`), MLP-MeanVar (``weights``, default the shipped
    kernel-view file ``onboard.mlp.default_kernel_weights_path``) as the blend's prior value of
    unread points' cells."""
    from onboard import mlp
    opts = {"sigma_max": KERNEL_SIGMA_MAX, "growth_per_step": KERNEL_GROWTH_PER_STEP, **(adaptive_options or {})}
    w = mlp.load_weights(weights or mlp.default_kernel_weights_path()) if meanvar else None
    return mlp.AiEstimator([int(seed), 7, int(sysid)], w, mlp.AdaptiveStdConfig(**opts), meanvar=meanvar)


def unused_kernel_weights(weights) -> str | None:
    """The one-line refusal of an ``--mlp-weights`` file the kernel map would not load (MeanVar is
    off there: :data:`KERNEL_MEANVAR`), or None. An operator's file that would silently go unused
    is an error, not a warning; ``onboard`` and ``experiments run`` both refuse it."""
    if weights is None or KERNEL_MEANVAR:
        return None
    return (f"--mlp-weights {weights}: the kernel map (--estimator kernel, the default) flies without "
            f"MLP-MeanVar and loads no weights; --estimator samples flies the sample map's MeanVar")


def make_estimator(no_ai: bool, weights: Path | None, seed: int, sysid: int,
                   estimator: str = DEFAULT_ESTIMATOR) -> tuple[Estimator, str]:
    """(estimator, method name). ``estimator="kernel"``: 'd2oc-ai-kernel' with MLP-AdaptiveStd on
    the kernel drive (:func:`kernel_virtual`; MeanVar as :data:`KERNEL_MEANVAR` says, from
    ``weights`` or the shipped kernel-view file), or 'd2oc-kernel' with ``--no-ai`` or without the
    AI module (the empirical estimator returned is unused by the kernel policy; torch is never
    imported). ``--no-ai`` or a missing AI module gives
    EmpiricalEstimator ('d2oc'); otherwise MLP-MeanVar + MLP-AdaptiveStd ('d2oc-ai'), built as
    the in-process harness builds it (``experiments.ai_methods``: torch generator seeded from
    [seed, 7, sysid])."""
    if estimator == "kernel":
        unused = unused_kernel_weights(weights)
        if unused:
            raise AgentConfigError(unused)
        if no_ai:
            return EmpiricalEstimator(), "d2oc-kernel"
        try:
            return kernel_virtual(seed, sysid, weights=weights), "d2oc-ai-kernel"
        except (OSError, ValueError, ImportError) as exc:
            if weights is not None:    # asked for by name: a bad file is the operator's error
                raise AgentConfigError(f"--mlp-weights {weights}: {exc}") from exc
            log.warning("agent %d: cannot build the kernel drive's MLPs (%s); flying d2oc-kernel", sysid, exc)
            return EmpiricalEstimator(), "d2oc-kernel"
    if no_ai:
        return EmpiricalEstimator(), "d2oc"
    try:
        from onboard import mlp  # the AI module is optional: without it the agent flies d2oc
    except ImportError as exc:
        log.warning("agent %d: AI module unavailable (%s); flying d2oc without MLPs", sysid, exc)
        return EmpiricalEstimator(), "d2oc"
    try:
        w = mlp.load_weights(weights or mlp.default_weights_path())
        return mlp.AiEstimator([int(seed), 7, int(sysid)], w, mlp.AdaptiveStdConfig(), meanvar=True), "d2oc-ai"
    except (OSError, ValueError, ImportError) as exc:
        if weights is not None:    # asked for by name: a bad file is the operator's error
            named = str(weights) in str(exc)
            raise AgentConfigError(f"--mlp-weights: {exc}" if named else f"--mlp-weights {weights}: {exc}") from exc
        log.warning("agent %d: cannot build the MLPs (%s); flying d2oc without MLPs", sysid, exc)
        return EmpiricalEstimator(), "d2oc"
