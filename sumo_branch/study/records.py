"""The files of a study directory: where an episode's record lives, atomic writes, reads.

Shared by :mod:`.runner` (which writes them) and :mod:`.tables` (which reads them), so
neither imports the other.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def episode_path(out_dir: Path, episode_id: str) -> Path:
    """Where an episode's record is stored."""
    return out_dir / "episodes" / f"{episode_id}.json"


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(text, encoding="utf-8")
    os.replace(temporary, path)


def read_record(path: Path) -> dict[str, Any] | None:
    """An episode record, ``None`` when unreadable (then it is run again)."""
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and "spec" in record else None
