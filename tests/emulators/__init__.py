"""Device emulators on pseudo-terminals: the real drivers talk to them byte for byte."""
