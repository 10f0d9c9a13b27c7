"""The output folder of every command (``--out``)."""

import os
from pathlib import Path

from stap_drake.errors import ScenarioError


def prepare_out(out: str) -> Path:
    """Creates the ``--out`` folder before any work starts, so a long run is not lost at the end.

    Args:
        out: the folder named by ``--out``.

    Returns:
        The folder.

    Raises:
        ScenarioError: it cannot be created or written to.
    """
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ScenarioError(f"--out: cannot create {out}: {e.strerror or e}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ScenarioError(f"--out: cannot write to {out}: permission denied")
    return path
