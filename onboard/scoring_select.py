"""Which scoring model the agent flies with: the MLPs (d2oc-ai) or the empirical statistics."""
from __future__ import annotations

import logging
from pathlib import Path

from .core import EmpiricalScoring, ScoringModel

__all__ = ["make_scoring"]

log = logging.getLogger(__name__)


def make_scoring(no_ai: bool, weights: Path | None, seed: int, sysid: int) -> tuple[ScoringModel, str]:
    """(model, method name). ``--no-ai`` or a missing AI module gives EmpiricalScoring ('d2oc');
    otherwise the AI module's own per-agent factory ('d2oc-ai'). Torch loads only here."""
    if no_ai:
        return EmpiricalScoring(), "d2oc"
    try:
        from onboard import mlp
    except ImportError as exc:
        log.warning("agent %d: AI module unavailable (%s); flying d2oc without MLPs", sysid, exc)
        return EmpiricalScoring(), "d2oc"
    factory = getattr(mlp, "make_agent_scoring", None)
    try:
        if factory is not None:
            return factory(sysid=sysid, seed=seed, weights=weights), "d2oc-ai"
        # the same construction as experiments.ai_methods.ai_policy's per-agent factory
        w = mlp.load_weights(weights or mlp.default_weights_path())
        return mlp.AiScoring([int(seed), 7, int(sysid)], w, mlp.AdaptiveStdConfig(), meanvar=True), "d2oc-ai"
    except (OSError, ValueError, ImportError) as exc:
        if weights is not None:    # asked for by name: a bad file is the operator's error
            from .errors import AgentConfigError
            named = str(weights) in str(exc)
            raise AgentConfigError(f"--mlp-weights: {exc}" if named else f"--mlp-weights {weights}: {exc}") from exc
        log.warning("agent %d: cannot build the MLPs (%s); flying d2oc without MLPs", sysid, exc)
        return EmpiricalScoring(), "d2oc"
