"""sim (built by later issues)."""
