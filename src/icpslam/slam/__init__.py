"""slam (built by later issues)."""
