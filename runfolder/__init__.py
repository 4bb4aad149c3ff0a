"""runs: the run-folder room, under both the ground station and the experiments (DESIGN §3, §7).

It owns the run-folder format (``folder``), the typed and versioned ``summary.json``
(``summary``), the team-map rule (``teammap``) and the report with its figures (``report``,
``figures``). It imports ``comms`` and third-party libraries only; scoring against a known truth
stays with the callers, which pass the W2 values in through the summary.
"""
from __future__ import annotations

from .errors import RunFolderError, SummaryError
from .figures import fig_mlp_loss, fig_panels, fig_w2
from .folder import SUMMARY_NAME, RunData, read_run, read_summary, write_run, write_summary
from .report import w2_curves, write_report
from .summary import HARNESSES, SCHEMA_VERSION, RunSummary, Series, json_safe
from .teammap import team_map

__all__ = [
    "HARNESSES", "RunData", "RunFolderError", "RunSummary", "SCHEMA_VERSION", "SUMMARY_NAME", "Series",
    "SummaryError", "fig_mlp_loss", "fig_panels", "fig_w2", "json_safe", "read_run", "read_summary",
    "team_map", "w2_curves", "write_report", "write_run", "write_summary",
]
