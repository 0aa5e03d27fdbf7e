"""Reading a JSON file a user pointed at: a clear one-line error instead of a traceback.

    >>> d = read_json(path)                                  # "PATH is not readable JSON: …" on failure
    >>> d = read_json(path, what="a readable skill file")    # "PATH is not a readable skill file: …"
"""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.errors import UserError


def read_json(path: Path, what: str = "readable JSON"):
    """The parsed content of ``path``; a UserError "``path`` is not ``what``: reason" if it cannot be read or parsed."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"{path} is not {what}: {e}") from None
