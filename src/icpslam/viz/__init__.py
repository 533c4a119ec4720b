"""viz (built by later issues)."""
