"""The icpslam command line (``icpslam.cli.main``): one module per command, each thin: parse, call
:mod:`icpslam.runs`, print."""
