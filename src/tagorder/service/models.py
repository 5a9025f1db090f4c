"""The service's tables (SQLAlchemy 2 declarative). The schema is made by the Alembic
migrations in ``migrations/``, never by ``create_all``."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import (
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


def now() -> dt.datetime:
    """The current time, UTC, timezone-aware."""
    return dt.datetime.now(dt.UTC)


class Base(DeclarativeBase):
    pass


class Token(Base):
    """An API token: only its SHA-256 is stored."""

    __tablename__ = "tokens"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    scope: Mapped[str] = mapped_column(String(16))
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=now)
    revoked: Mapped[bool] = mapped_column(Boolean, default=False)


class Shelf(Base):
    __tablename__ = "shelves"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    updated_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=now)


class CatalogItem(Base):
    """One catalogued item: its shelf and 0-based position along +x."""

    __tablename__ = "catalog_items"
    __table_args__ = (UniqueConstraint("shelf_id", "position"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    shelf_id: Mapped[int] = mapped_column(ForeignKey("shelves.id", ondelete="CASCADE"),
                                          index=True)
    epc: Mapped[str] = mapped_column(String(128), unique=True)
    position: Mapped[int] = mapped_column(Integer)
    label: Mapped[str] = mapped_column(Text, default="")


class Survey(Base):
    """An uploaded survey bundle and its processing state.

    ``status`` is one of receiving (a live survey still streaming its reads:
    :mod:`tagorder.service.live`), abandoned (a live survey that sent no chunk for
    ``Settings.abandon_after_s``: it takes no more, its chunks are kept until it is
    deleted), queued, running, done, failed. ``digest`` is the SHA-256 of the bundle's
    files (names and contents), so the same survey uploaded twice, even archived
    differently or streamed live, is one survey; while a survey is receiving (or
    abandoned) it is ``live-<hex>``, a placeholder. ``reads_received`` counts a live
    survey's reads so far (None for an uploaded bundle); ``last_chunk_at`` is when it
    last received a chunk (when it was opened, before the first).
    """

    __tablename__ = "surveys"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    digest: Mapped[str] = mapped_column(String(64), unique=True)
    status: Mapped[str] = mapped_column(String(16), index=True, default="queued")
    filename: Mapped[str] = mapped_column(String(400), default="")
    size_bytes: Mapped[int] = mapped_column(Integer, default=0)
    method: Mapped[str] = mapped_column(String(64), default="default")
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    result_json: Mapped[str | None] = mapped_column(Text, nullable=True)
    notes_json: Mapped[str] = mapped_column(Text, default="[]")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    reads_received: Mapped[int | None] = mapped_column(Integer, nullable=True)
    last_chunk_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True),
                                                              nullable=True)
    worker: Mapped[str | None] = mapped_column(String(200), nullable=True)
    heartbeat_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True),
                                                             nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=now)
    started_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True),
                                                           nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True),
                                                            nullable=True)


class Measurement(Base):
    """One survey's measured order of one shelf (the shelf's survey history)."""

    __tablename__ = "measurements"
    __table_args__ = (UniqueConstraint("survey_id", "shelf_id"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    survey_id: Mapped[int] = mapped_column(ForeignKey("surveys.id", ondelete="CASCADE"),
                                           index=True)
    shelf_id: Mapped[int] = mapped_column(ForeignKey("shelves.id", ondelete="CASCADE"),
                                          index=True)
    order_json: Mapped[str] = mapped_column(Text)
    n_misplaced: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=now)


class Alert(Base):
    """A misplaced item: where it was found and where it belongs.

    ``status`` is open, acked or resolved; one unresolved alert per (shelf, epc), which
    the database enforces (the partial unique index ``uq_alerts_unresolved``).
    """

    __tablename__ = "alerts"
    __table_args__ = (Index("uq_alerts_unresolved", "shelf_id", "epc", unique=True,
                            sqlite_where=text("status != 'resolved'"),
                            postgresql_where=text("status != 'resolved'")),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    shelf_id: Mapped[int] = mapped_column(ForeignKey("shelves.id", ondelete="CASCADE"),
                                          index=True)
    survey_id: Mapped[int] = mapped_column(ForeignKey("surveys.id", ondelete="CASCADE"))
    epc: Mapped[str] = mapped_column(String(128), index=True)
    label: Mapped[str] = mapped_column(Text, default="")
    status: Mapped[str] = mapped_column(String(16), index=True, default="open")
    found_rank: Mapped[int] = mapped_column(Integer)
    found_x_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    found_between_json: Mapped[str] = mapped_column(Text)
    expected_position: Mapped[int] = mapped_column(Integer)
    belongs_between_json: Mapped[str] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=now)
    acked_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True),
                                                         nullable=True)
    resolved_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True),
                                                            nullable=True)


class Notification(Base):
    """Outbox: one alert to send on one channel (webhook, email), retried with backoff."""

    __tablename__ = "notifications"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    alert_id: Mapped[int] = mapped_column(ForeignKey("alerts.id", ondelete="CASCADE"))
    channel: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16), index=True, default="pending")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    next_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=now)
    last_error: Mapped[str | None] = mapped_column(Text, nullable=True)
