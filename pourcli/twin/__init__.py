"""Digital twins: the simulated rig fitted to pours recorded on a real rig (README, "Digital twin")."""
