"""Maintainer tools: executing the lecture notebooks (``execute_notebooks``), and keeping the
shipped agents small (``half_precision`` for weights, ``compress_logs`` for training logs)."""
