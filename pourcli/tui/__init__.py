"""The live terminal dashboard (Textual). Core modules never import this package."""

from pourcli.tui.app import PourDashboard, RecordDashboard, ReplayDashboard, replay, run_with_dashboard

__all__ = ["PourDashboard", "RecordDashboard", "ReplayDashboard", "replay", "run_with_dashboard"]
