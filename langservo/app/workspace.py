"""Per-request folders of the web page, under one root the server may serve files from.

Every request writes into a new folder, so that two people using the page at once never see each
other's files; folders older than `max_age_s` are pruned when a new one is made, and the root is
removed when the server exits.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Workspace:
    root: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="langservo-app-")))
    max_age_s: float = 2 * 3600.0

    def __post_init__(self) -> None:
        self.root = Path(self.root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        atexit.register(shutil.rmtree, self.root, ignore_errors=True)

    def new_folder(self, kind: str) -> Path:
        """A fresh folder for one request ('segment', 'run', ...)."""
        self.prune()
        return Path(tempfile.mkdtemp(prefix=f"{kind}-", dir=self.root))

    def prune(self) -> None:
        cutoff = time.time() - self.max_age_s
        for child in self.root.iterdir():
            if child.is_dir() and child.stat().st_mtime < cutoff:
                shutil.rmtree(child, ignore_errors=True)
