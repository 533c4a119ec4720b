"""Reproducible studies: each a function returning its table, and an ``icpslam experiment ...`` command."""
