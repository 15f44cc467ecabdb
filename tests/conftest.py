"""Shared test setup: headless plotting (rendering is set up by ``import rlcourse``)."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
