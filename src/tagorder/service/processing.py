"""Processing one survey: the pipeline's ``locate_bundle`` on the stored bundle, then the
shelves' measured orders and the misplaced-item alerts recorded.

The server's catalogue is authoritative: when it knows any of the survey's EPCs, the
survey is diffed against the catalogue of those shelves (a ``catalog.csv`` inside the
bundle is then not used). When it knows none, the bundle's own ``catalog.csv``, if any, is
imported into the server's catalogue first (a note says so).
"""

from __future__ import annotations

import json
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from tagorder.model import Bundle, Result
from tagorder.order.slots import RATE
from tagorder.service.catalog import catalog_for, import_catalog
from tagorder.service.db import Database
from tagorder.service.models import Alert, Measurement, Notification, Shelf
from tagorder.service.settings import Settings


def locate_stored(db: Database, bundle_dir: Path, method: str, *,
                  misplaced_rate: float = RATE) -> tuple[Result, Bundle, list[str]]:
    """Load the bundle, choose its catalogue (module docstring), run the pipeline
    (``misplaced_rate``: the catalogue diff's prior rate, :mod:`tagorder.order.slots`).

    The database is used in short transactions only: none is open while locating."""
    from tagorder.io import load_bundle
    from tagorder.pipeline import locate_bundle

    bundle = load_bundle(bundle_dir)
    notes = list(bundle.notes)
    with db.session() as session:
        known = catalog_for(session, (str(e) for e in bundle.reads.epcs))
    if known is not None:
        if bundle.catalog is not None:
            notes.append("catalog.csv of the bundle not used: the server's catalogue "
                         "knows these items")
        bundle.catalog = known
    elif bundle.catalog is not None:
        with db.session() as session:
            shelves = import_catalog(session, bundle.catalog)
            names = ", ".join(s.name for s in shelves)
        notes.append("the server knew none of these items: the bundle's catalog.csv was "
                     f"imported (shelves {names})")
    result = locate_bundle(bundle, method, misplaced_rate=misplaced_rate)
    return result, bundle, notes


def record(session: Session, settings: Settings, survey_id: int, result: Result,
           bundle: Bundle) -> list[Alert]:
    """Measurements per shelf and alerts for misplaced items (one unresolved alert per
    shelf and item; a newer survey updates it). Returns the new alerts, each with its
    notifications queued."""
    if bundle.catalog is None:
        return []
    ranked = sorted(result.tags, key=lambda t: t.rank or 0)
    moved = {m.epc: m for m in result.misplacements}
    new: list[Alert] = []
    for name in bundle.catalog.shelves():
        shelf = session.scalar(select(Shelf).where(Shelf.name == name))
        if shelf is None:
            continue
        members = {str(e) for e in bundle.catalog.epc[bundle.catalog.shelf == name]}
        order = [t.epc for t in ranked if t.epc in members]
        here = [moved[e] for e in order if e in moved]
        session.add(Measurement(survey_id=survey_id, shelf_id=shelf.id,
                                order_json=json.dumps(order), n_misplaced=len(here)))
        for m in here:
            alert = session.scalar(select(Alert).where(
                Alert.shelf_id == shelf.id, Alert.epc == m.epc, Alert.status != "resolved"))
            fields = dict(survey_id=survey_id, label=m.label, found_rank=order.index(m.epc),
                          found_x_m=m.found_x_m,
                          found_between_json=json.dumps(list(m.found_between)),
                          expected_position=m.expected_position,
                          belongs_between_json=json.dumps(list(m.belongs_between)))
            if alert is None:
                alert = Alert(shelf_id=shelf.id, epc=m.epc, status="open", **fields)
                session.add(alert)
                session.flush()
                new.append(alert)
                for channel in channels(settings):
                    session.add(Notification(alert_id=alert.id, channel=channel))
            else:
                for k, v in fields.items():
                    setattr(alert, k, v)
    session.flush()
    return new


def channels(settings: Settings) -> list[str]:
    """The notification channels configured."""
    out = []
    if settings.webhook_url:
        out.append("webhook")
    if settings.smtp_host and settings.smtp_to:
        out.append("email")
    return out
