"""vision library."""
