"""Co-simulation master, CLI and direct in-process loop of the ANTSMC AUV system."""
