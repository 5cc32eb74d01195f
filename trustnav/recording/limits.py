"""When the recorder must stop writing (kept free of the bus and MCAP imports, for the CLI)."""

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class SpaceLimits:
    """When the recorder stops writing: the disk under its file nearly full, or the file at its
    cap. It then finishes the file (indexes and summary), so what it holds stays readable."""

    min_free_mb: float = 500.0
    #: 0: no cap
    max_size_mb: float = 0.0
    #: how often the file's size and the disk's free space are looked at [s]
    check_period_s: float = 1.0

    def problem(self, free_bytes: int, size_bytes: int, folder: Path) -> str | None:
        """Why recording must stop now, or None."""
        if self.max_size_mb and size_bytes >= self.max_size_mb * 1e6:
            return f"the recording reached {size_bytes / 1e6:.1f} MB (cap {self.max_size_mb:g} MB)"
        if free_bytes < self.min_free_mb * 1e6:
            return (
                f"{free_bytes / 1e6:.0f} MB free on the disk under {folder} "
                f"(at least {self.min_free_mb:g} MB must stay free)"
            )
        return None
