"""Practice and GSSP (the paper's Algorithm 1): `practice` pours practices, `state` is the run's JSON
file, `algorithm` runs batch and gradual GSSP. The dashboard's jobs for them are in `pourcli.jobs`."""
