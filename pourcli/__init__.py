"""pourcli: teach a robot to pour accurately (peephole LSTM + GSSP)."""

__version__ = "0.1.0"
