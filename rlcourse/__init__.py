"""rlcourse: the importable core of the rlcourse deep reinforcement learning course.

Importing the package registers the course's own environments with Gymnasium under the
``rlcourse/`` namespace (for example ``rlcourse/ShortCorridor-v0``).
"""

import os

# Rendering is headless (rgb_array) and silent. SDL's "offscreen" video driver needs no display
# and, unlike "dummy", still lets highway-env draw (with "dummy" its frames come out blank).
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

from rlcourse import envs as _envs  # noqa: F401  (registers the environments)

__version__ = "0.1.0"
