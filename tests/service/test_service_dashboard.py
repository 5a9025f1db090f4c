"""The dashboard in a real browser: Playwright driving the distribution's Chromium
against ``tagorder serve``. Set ``TAGORDER_SCREENSHOT=docs/dashboard.png`` to refresh the
README's picture."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from conftest import archive, bearer, make_token, wait_status

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]


@pytest.fixture(scope="module")
def browser():
    if not shutil.which(CHROMIUM):
        reason = f"{CHROMIUM} is not installed (scripts/test-deps.sh installs it)"
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield b
        b.close()


def test_dashboard(browser, shelves, server_factory, tmp_path):
    import httpx

    db_url = f"sqlite:///{tmp_path / 'dash.db'}"
    up, staff, admin = (make_token(db_url, s) for s in ("upload", "staff", "admin"))
    srv = server_factory(db_url)
    r = httpx.post(srv.url + "/api/catalogs", headers=bearer(admin), timeout=60,
                   files={"file": ("c.csv", (shelves[1] / "catalog.csv").read_bytes())})
    assert r.status_code == 201
    r = httpx.post(srv.url + "/api/surveys", headers=bearer(up), timeout=60,
                   files={"file": ("s.tar.gz", archive(shelves[1]))})
    j = wait_status(srv.get, r.json()["id"])
    assert j["status"] == "done", j["error"]
    misplaced = set(j["result"]["misplaced"])
    assert misplaced
    # a live survey streaming its reads (tagorder survey --upload): shown receiving
    live = httpx.post(srv.url + "/api/surveys/live", headers=bearer(up), timeout=60,
                      json={"survey_json": "{}", "name": "aisle-3"}).json()["id"]
    head_r = "time_s,epc,antenna,frequency_hz,phase_rad,rssi_dbm,channel,doppler_hz\n"
    chunks = [{"reads": head_r + "0.5,E1,1,9.2e8,1.0,-50,1,0\n",
               "poses": "time_s,x_m,y_m,z_m,heading_rad\n0.0,0,0,0,0\n"},
              {"reads": "1.5,E1,1,9.2e8,1.1,-50,1,0\n1.6,E2,1,9.2e8,1.1,-50,1,0\n",
               "poses": "2.0,0.2,0,0,0\n"}]
    assert httpx.put(f"{srv.url}/api/surveys/{live}/chunks/0", headers=bearer(up),
                     json=chunks[0], timeout=60).status_code == 200

    page = browser.new_page(viewport={"width": 1500, "height": 1000})
    requests: list[str] = []
    page.on("request", lambda req: requests.append(req.url))
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url + "/")
    page.wait_for_selector("#measured tr[data-epc]")
    item = f"#live li[data-survey='{live}']"
    page.wait_for_selector(item)
    assert "aisle-3: receiving, 1 reads so far" in page.inner_text(item)
    assert httpx.put(f"{srv.url}/api/surveys/{live}/chunks/1", headers=bearer(up),
                     json=chunks[1], timeout=60).status_code == 200
    page.wait_for_function(  # the page follows the survey as it arrives
        f"document.querySelector(\"{item} .reads\").textContent === '3 reads'")
    # measured order beside the catalogue, misplaced items marked with where they belong
    rows = page.locator("#measured tr[data-epc]")
    assert rows.count() == 10
    marked = {rows.nth(i).get_attribute("data-epc") for i in range(10)
              if "misplaced" in (rows.nth(i).get_attribute("class") or "")}
    assert marked == misplaced
    first = page.locator("#measured tr.misplaced").first
    assert "belongs at" in first.inner_text()
    assert page.locator("#catalogue tr").count() == 11  # header + 10 items
    assert page.locator("#catalogue tr.misplaced").count() == len(misplaced)
    assert page.locator("#history tr").count() == 2
    # the hologram picture loads
    page.wait_for_function(
        "document.querySelector('#hologram') && document.querySelector('#hologram').complete"
        " && document.querySelector('#hologram').naturalWidth > 100", timeout=120_000)
    # open alerts, acknowledged from the page with a staff token
    alerts = page.locator("#alerts li.alert")
    assert alerts.count() == len(misplaced)
    if path := os.environ.get("TAGORDER_SCREENSHOT"):
        page.screenshot(path=path, full_page=True)
    shot = tmp_path / "dashboard.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page.fill("#token", "tgo_wrong")
    alerts.first.locator("button.ack").click()
    page.wait_for_function("document.querySelector('#message').textContent.includes('401')")
    page.fill("#token", staff)
    aid = int(alerts.first.get_attribute("data-alert"))
    alerts.first.locator("button.ack").click()
    page.wait_for_function(f"!document.querySelector('#alerts li[data-alert=\"{aid}\"]')")
    assert srv.get("/api/alerts?status=acked").json()[0]["id"] == aid
    second = page.locator("#alerts li.alert").first
    aid2 = int(second.get_attribute("data-alert"))
    second.locator("button.resolve").click()
    page.wait_for_function(f"!document.querySelector('#alerts li[data-alert=\"{aid2}\"]')")
    assert aid2 in [a["id"] for a in srv.get("/api/alerts?status=resolved").json()]
    # the survey goes silent: the service's maintenance (here with a clock 25 h on)
    # marks it abandoned, and the page says so, with the reads it kept
    import datetime as dt

    from tagorder.service import Settings
    from tagorder.service.db import Database
    from tagorder.service.models import now
    from tagorder.service.worker import Workers

    db = Database(db_url)
    try:
        later = now() + dt.timedelta(hours=25)
        sweep = Workers(db, Settings(db_url=db_url, workers=0), clock=lambda: later)
        assert sweep.abandon_stale() == [live]
    finally:
        db.dispose()
    page.wait_for_selector(f"{item}.abandoned")
    text = page.inner_text(item)
    assert "aisle-3: abandoned, no chunk since" in text and "3 reads kept" in text, text
    assert not errors
    # every asset from the app itself: no CDN
    assert requests and all(u.startswith(srv.url) for u in requests), requests
    page.close()


def test_assets_are_packaged():
    import tagorder.service as service

    static = Path(service.__file__).parent / "static"
    html = (static / "index.html").read_text()
    assert "http://" not in html and "https://" not in html
    for name in ("index.html", "app.js", "style.css"):
        assert (static / name).is_file()
