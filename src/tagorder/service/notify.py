"""Alert notifications out: a webhook (JSON POST) and e-mail (SMTP), from an outbox table.

Each new alert queues one :class:`~tagorder.service.models.Notification` per configured
channel in the same transaction that records it, so none is lost when the process dies.
The notifier thread sends what is due; a failed try is retried after
``notify_backoff_s · 2^(attempt-1)`` seconds, up to ``notify_attempts`` tries, then the
notification is marked failed with the last error. A webhook answer other than 2xx counts
as a failure.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import smtplib
import threading
from email.message import EmailMessage
from typing import Any

import httpx
from sqlalchemy import select

from tagorder.service.db import Database
from tagorder.service.models import Alert, Notification, Shelf, now
from tagorder.service.settings import Settings

log = logging.getLogger("tagorder.service")


def alert_json(alert: Alert, shelf: Shelf) -> dict[str, Any]:
    """The JSON form of an alert (the API's and the webhook's)."""
    return {
        "id": alert.id,
        "status": alert.status,
        "shelf_id": shelf.id,
        "shelf": shelf.name,
        "survey_id": alert.survey_id,
        "epc": alert.epc,
        "label": alert.label,
        "found": {"rank": alert.found_rank, "x_m": alert.found_x_m,
                  "between": json.loads(alert.found_between_json)},
        "belongs": {"position": alert.expected_position,
                    "between": json.loads(alert.belongs_between_json)},
        "created_at": _iso(alert.created_at),
        "acked_at": _iso(alert.acked_at),
        "resolved_at": _iso(alert.resolved_at),
    }


def _iso(t: dt.datetime | None) -> str | None:
    if t is None:
        return None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.UTC)
    return t.isoformat()


def send_webhook(url: str, payload: dict[str, Any], timeout_s: float = 10.0) -> None:
    r = httpx.post(url, json=payload, timeout=timeout_s)
    if not 200 <= r.status_code < 300:
        raise RuntimeError(f"webhook answered HTTP {r.status_code}")


def send_email(settings: Settings, payload: dict[str, Any]) -> None:
    msg = EmailMessage()
    msg["From"] = settings.smtp_from
    msg["To"] = ", ".join(settings.smtp_to)
    label = payload["label"] or payload["epc"]
    msg["Subject"] = f"tagorder: misplaced {label} on shelf {payload['shelf']}"
    between = payload["belongs"]["between"]
    found = payload["found"]["between"]
    msg.set_content(
        f"{label} ({payload['epc']}) is misplaced on shelf {payload['shelf']}.\n"
        f"Found at place {payload['found']['rank']} (x = {payload['found']['x_m']} m), "
        f"between {found[0]} and {found[1]}.\n"
        f"Belongs at catalogue position {payload['belongs']['position']}, between "
        f"{between[0]} and {between[1]}.\n"
        f"Alert {payload['id']}, survey {payload['survey_id']}.\n")
    with smtplib.SMTP(settings.smtp_host or "localhost", settings.smtp_port,
                      timeout=10) as smtp:
        smtp.send_message(msg)


class Notifier:
    """Sends due notifications until ``stop`` is set."""

    def __init__(self, db: Database, settings: Settings) -> None:
        self.db = db
        self.settings = settings

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                busy = self.send_due()
            except Exception:
                log.exception("sending notifications failed")
                busy = False
            if not busy:
                stop.wait(min(self.settings.poll_s, 1.0))

    def send_due(self) -> bool:
        """Try every due notification once; True if there were any."""
        with self.db.session() as session:
            due = session.execute(
                select(Notification, Alert, Shelf)
                .join(Alert, Alert.id == Notification.alert_id)
                .join(Shelf, Shelf.id == Alert.shelf_id)
                .where(Notification.status == "pending", Notification.next_at <= now())
                .order_by(Notification.id).limit(20)).all()
            work = [(n.id, n.channel, n.attempts, alert_json(a, s)) for n, a, s in due]
        for nid, channel, attempts, payload in work:
            error = None
            try:
                if channel == "webhook":
                    send_webhook(self.settings.webhook_url or "", {"alert": payload})
                else:
                    send_email(self.settings, payload)
            except Exception as exc:
                error = f"{type(exc).__name__}: {exc}"
            with self.db.session() as session:
                n = session.get(Notification, nid)
                if n is None:
                    continue
                n.attempts = attempts + 1
                if error is None:
                    n.status = "sent"
                    n.last_error = None
                else:
                    n.last_error = error
                    if n.attempts >= self.settings.notify_attempts:
                        n.status = "failed"
                    else:
                        wait = self.settings.notify_backoff_s * 2 ** (n.attempts - 1)
                        n.next_at = now() + dt.timedelta(seconds=wait)
        return bool(work)
