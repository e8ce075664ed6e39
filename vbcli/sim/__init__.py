"""sim library."""
