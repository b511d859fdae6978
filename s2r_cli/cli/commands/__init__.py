"""One module per ``s2r`` command."""
