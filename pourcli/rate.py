"""The loop rate: every pour is stepped at TICK_HZ, and the models learn from trials recorded at it."""

TICK_HZ = 60.0
