"""asr library."""
