"""The service's settings: one frozen dataclass, filled from the CLI or from tests."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from tagorder.order.slots import RATE, check_rate


def default_data_dir() -> Path:
    """``$TAGORDER_DATA_DIR`` or ``./tagorder-data``."""
    return Path(os.environ.get("TAGORDER_DATA_DIR", "tagorder-data"))


@dataclass(frozen=True)
class Settings:
    """Everything :func:`tagorder.service.create_app` needs.

    Attributes
    ----------
    db_url : str or None
        SQLAlchemy URL (``postgresql+psycopg://user@host:port/db``); None for the embedded
        SQLite file ``data_dir/tagorder.db``.
    data_dir : Path
        Where uploaded surveys are kept (``data_dir/surveys/<digest>/``).
    max_upload_bytes : int
        Bigger uploads are answered 413.
    workers : int
        Processing threads (0: none; surveys stay queued, for tests of the queue).
    method : str
        The localization method surveys are processed with.
    misplaced_rate : float
        Prior probability that a book is misplaced, in (0, 1), for the catalogue diff of
        methods with σ's (the default's): an item is alerted only where P(out of place)
        ≥ 0.99, the smaller of the three-book test and the shelf posterior at this rate
        (:mod:`tagorder.order.misplaced`). Checked when the settings are made.
    lease_s : float
        A running survey whose worker has not been heard of for this long (the process
        died) is taken up again by another worker.
    max_attempts : int
        A survey interrupted this many times is failed, not retried forever.
    poll_s : float
        How often idle workers look for queued surveys.
    abandon_after_s : float
        A live survey that has received no chunk for this long (24 h) is marked
        abandoned by the workers' maintenance (at most a minute late; none runs with
        ``workers`` 0): it refuses further chunks and its finish (410), and its chunks
        stay in ``data_dir/live/<id>/`` until it is deleted (``DELETE /api/surveys/{id}``,
        admin). 0: never.
    webhook_url : str or None
        Alerts are POSTed here as JSON.
    smtp_host, smtp_port, smtp_from, smtp_to : str, int, str, tuple of str
        Alerts are e-mailed through this server when ``smtp_host`` and ``smtp_to`` are set.
    notify_attempts : int
        Tries per notification before it is marked failed.
    notify_backoff_s : float
        Wait after the first failed try; doubled after each further one.
    """

    db_url: str | None = None
    data_dir: Path = field(default_factory=default_data_dir)
    max_upload_bytes: int = 200 * 1024 * 1024
    workers: int = 1
    method: str = "default"
    misplaced_rate: float = RATE
    lease_s: float = 60.0
    max_attempts: int = 3
    poll_s: float = 0.5
    abandon_after_s: float = 24 * 3600.0
    webhook_url: str | None = None
    smtp_host: str | None = None
    smtp_port: int = 25
    smtp_from: str = "tagorder@localhost"
    smtp_to: tuple[str, ...] = ()
    notify_attempts: int = 5
    notify_backoff_s: float = 1.0

    def __post_init__(self) -> None:
        check_rate(self.misplaced_rate)

    def url(self) -> str:
        """The database URL in use."""
        if self.db_url:
            return self.db_url
        return f"sqlite:///{(Path(self.data_dir) / 'tagorder.db').resolve()}"
