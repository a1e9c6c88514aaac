"""Recording human demonstrations: `plans` (what to record), `demonstrators` and `hardware` (who
pours), `operators` (who decides between demos), `loop` (the record loop) and `quality` (checks of
recorded trials)."""
