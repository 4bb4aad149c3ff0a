"""Which estimator the agent flies with: the MLPs (d2oc-ai), the empirical statistics (d2oc), or
the kernel map (d2oc-kernel, ``--estimator kernel``: its policy, ``onboard.kernel_policy``, keeps
its own statistics and uses no MLP)."""
from __future__ import annotations

import logging
from pathlib import Path

from .core import EmpiricalEstimator, Estimator

__all__ = ["make_estimator"]

from .errors import AgentConfigError

log = logging.getLogger(__name__)


def make_estimator(no_ai: bool, weights: Path | None, seed: int, sysid: int,
                   estimator: str = "samples") -> tuple[Estimator, str]:
    """(estimator, method name). ``estimator="kernel"`` gives 'd2oc-kernel' (the sample-map
    estimator returned is unused by its policy; no MLP is built, so torch is never imported).
    ``--no-ai`` or a missing AI module gives EmpiricalEstimator ('d2oc'); otherwise MLP-MeanVar +
    MLP-AdaptiveStd ('d2oc-ai'), built as the in-process harness builds it
    (``experiments.ai_methods``: torch generator seeded from [seed, 7, sysid])."""
    if estimator == "kernel":
        if weights is not None:
            log.warning("agent %d: --estimator kernel flies without MLPs; --mlp-weights is not used", sysid)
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
