"""mapping (built by later issues)."""
