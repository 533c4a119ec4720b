"""datasets (built by later issues)."""
