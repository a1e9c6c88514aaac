"""Dashboard widgets: the braille plot and the status panel."""
