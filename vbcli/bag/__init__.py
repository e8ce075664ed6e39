"""bag library."""
