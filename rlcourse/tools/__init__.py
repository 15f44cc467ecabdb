"""Maintainer tools: executing the lecture notebooks."""
