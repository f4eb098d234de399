"""What `priboot report` shows (no imports: the CLI reads the defaults for its --help)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class ReportOptions:
    worst: int = 5  # routes shown in full (events and clips), lowest DS first
    clips_per_route: int = 3
    clips: bool = True
