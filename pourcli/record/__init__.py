"""Recording human demonstrations: `plans` (what to record), `demonstrators` and `hardware` (who
pours), `operators` (who decides between demos) and `loop` (the record loop).
The checks of recorded trials are in `pourcli.trial_quality` (listings use them too)."""
