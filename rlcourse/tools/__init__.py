"""Maintainer tools: executing the lecture notebooks (``execute_notebooks``), keeping the
shipped agents small (``half_precision`` for weights, ``compress_logs`` for training logs), and
writing RESULTS.md from the files that hold its numbers (``results``)."""
