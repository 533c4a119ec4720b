"""fastslam (built by later issues)."""
