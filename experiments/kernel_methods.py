"""D²OC on the kernel estimator (``--estimator kernel``), registered with :mod:`experiments.team`.

- ``d2oc-kernel``: every agent flies ``onboard.kernel_policy.KernelD2ocPolicy`` (kernel map of its
  own readings fused with its peers' per-origin statistics, exploration of unread cells, no MLP);
- ``d2oc-ai-kernel``: the same with MLP-AdaptiveStd giving the drive's points their virtual std
  (``onboard.estimators.kernel_virtual``, built as the networked agent builds it); MLP-MeanVar as
  the blend's prior value of unread points' cells is the option ``kernel_meanvar`` (off).

Options (``MissionConfig.options``): ``kernel`` (dict of :class:`onboard.core.kernel.KernelConfig`
fields), ``kernel_exchange`` (dict of :class:`onboard.kernel_policy.KernelExchangeConfig` fields),
``adaptive`` (d2oc-ai-kernel: dict of :class:`onboard.mlp.AdaptiveStdConfig` fields over the kernel
drive's defaults), ``kernel_meanvar`` (MLP-MeanVar's μ of unread points as the blend's prior
value; default ``onboard.estimators.KERNEL_MEANVAR``, off), ``mlp_weights`` (its weights file;
default the shipped kernel-view file), ``kernel_keys_dir`` (a directory of ``python -m comms keys
init`` for the agents: field mode's origin signatures, every agent signing its blocks and
verifying every other origin's as ``onboard --field`` does; default none).
The summary's extras carry ``kernel_bytes_sent``, ``kernel_msgs_sent`` and
``kernel_blocks_unverified`` per agent. The kernel message is the agent's only exchange message
(no sample set goes out).
"""
from __future__ import annotations

from onboard.core.kernel import KernelConfig
from onboard.estimators import KERNEL_MEANVAR
from onboard.kernel_policy import KernelD2ocPolicy, KernelExchangeConfig

from .team import MissionContext, TeamPlan, register, typed_options

__all__ = ["kernel_plan", "KERNEL_METHODS"]

KERNEL_METHODS = {"d2oc": "d2oc-kernel", "d2oc-ai": "d2oc-ai-kernel"}
"""The kernel-estimator variant of each sample-map method (``--estimator kernel``)."""


def kernel_plan(ctx: MissionContext, ai: bool = False) -> TeamPlan:
    kopts = dict(ctx.options.get("kernel") or {})
    kopts.setdefault("sensor_noise_rel", ctx.cfg.sensor_noise_rel)  # the agent's sensor knowledge
    kcfg = typed_options(KernelConfig, kopts, "kernel")
    xcfg = typed_options(KernelExchangeConfig, ctx.options.get("kernel_exchange"), "kernel_exchange")
    aopts = dict(ctx.options.get("adaptive") or {})
    if ai:
        from onboard.estimators import kernel_virtual
        from onboard.mlp import AdaptiveStdConfig
        typed_options(AdaptiveStdConfig, aopts, "adaptive")   # names checked before any agent is built
    mv = bool(ctx.options.get("kernel_meanvar", KERNEL_MEANVAR))
    weights = ctx.options.get("mlp_weights")
    n = len(ctx.start_positions_m)
    signing = [None] * n
    keys_dir = ctx.options.get("kernel_keys_dir")
    if keys_dir:
        from comms.security.blocksign import BlockSigning
        signing = [BlockSigning.from_key_dir(keys_dir, "sim", f"agent{i + 1}", tuple(range(1, n + 1)))
                   for i in range(n)]
    pols = [KernelD2ocPolicy(kcfg, xcfg, kernel_virtual(ctx.seed, i + 1, aopts, weights, mv) if ai else None,
                             signing[i])
            for i in range(n)]

    def extras() -> dict:
        return {"kernel_bytes_sent": [p.bytes_sent for p in pols],
                "kernel_msgs_sent": [p.msgs_sent for p in pols],
                "kernel_blocks_unverified": [p.blocks_unverified for p in pols]}

    return TeamPlan(pols, sample_maps=False, extras=extras)


register("d2oc-kernel", kernel_plan)
register("d2oc-ai-kernel", lambda ctx: kernel_plan(ctx, ai=True))
