"""The live terminal dashboard (Textual). Core modules never import this package."""

from pourcli.tui.app import PourDashboard, ReplayDashboard, replay, run_with_dashboard

__all__ = ["PourDashboard", "ReplayDashboard", "replay", "run_with_dashboard"]
