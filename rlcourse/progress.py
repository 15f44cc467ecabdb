"""Progress bars that look right both in a terminal and in a notebook."""

from __future__ import annotations

import os
import sys

from tqdm.auto import tqdm


def progress_bar(total: int, desc: str, enabled: bool | None = None, unit: str = "step") -> tqdm:
    """A tqdm bar over ``total`` units.

    ``enabled=None`` shows the bar in notebooks and terminals and hides it when output goes to a
    file or CI log (``CI`` set, or standard error not a terminal), so logs are not flooded.
    """
    if enabled is None:
        in_notebook = "ipykernel" in sys.modules
        enabled = in_notebook or (sys.stderr.isatty() and not os.environ.get("CI"))
    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True,
                leave=True)
