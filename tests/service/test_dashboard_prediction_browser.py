"""The dashboard's predictions in headless Chromium: each drifter that declares a surfacing
interval shows its predicted 90 % region for its next expected surfacing, or for now once it is
overdue, with the time it refers to; overdue drifters are marked on the map and in the list.

The real service runs as a subprocess (as in test_dashboard_browser.py) with a horizon long enough
to predict from the sample's 2024 fixes to today."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

import httpx
import pytest

from tests.service.test_dashboard_browser import TIMEOUT_MS, Live, browser_context, live  # noqa: F401 - a fixture


@pytest.fixture(scope="module")
def live_long(settings, app, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    """The service with a horizon reaching from the sample's 2024 fixes to today."""
    tmp = tmp_path_factory.mktemp("dashboard-prediction")
    with live(settings.model_dir, tmp, DRIFTLOC_PREDICTION_MAX_HORIZON_S=str(10 * 366 * 86400)) as service:
        yield service


def _post(base: str, headers: dict[str, str], drifter: str, log: Any, interval_s: float) -> dict[str, Any]:
    r = httpx.post(f"{base}/drifters/{drifter}/logs", json=log.model_dump(mode="json"), headers=headers, timeout=60)
    assert r.status_code == 201, r.text
    r = httpx.patch(f"{base}/drifters/{drifter}", json={"surfacing_interval_s": interval_s}, headers=headers)
    assert r.status_code == 200, r.text
    return r.json()


def test_dashboard_shows_predicted_regions_and_overdue_drifters(browser_context, live_long, make_log, tmp_path):  # noqa: F811
    base, admin, operator = live_long.service.base_url, live_long.admin, live_long.operator_key
    late = _post(base, admin, "late-1", make_log(31, steps=4), 86400.0)  # due a day after its 2024 fix
    ahead = _post(base, admin, "ontime-2", make_log(32, steps=4), 5 * 365 * 86400.0)  # due in 5 years
    assert late["overdue"] is True and ahead["overdue"] is False

    page = browser_context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
    page.goto(f"{base}/")
    page.wait_for_selector('body[data-state="needs-key"]')
    page.fill("#api-key", operator)
    page.click('#key-form button[type="submit"]')
    page.wait_for_selector('body[data-state="ready"]')
    errors[:] = [e for e in errors if "401" not in e]  # the browser logs the requests refused before the key

    overdue = page.locator('[data-role="prediction"][data-drifter-id="late-1"]')
    overdue.wait_for(state="attached")
    assert "overdue" in overdue.get_attribute("class").split()
    # an overdue drifter: the region for now (the coming whole hour; the page asked just now)
    now_at = datetime.fromisoformat(overdue.get_attribute("data-time").replace("Z", "+00:00"))
    assert now_at.minute == now_at.second == 0 and -600 < (now_at - datetime.now(UTC)).total_seconds() <= 3600
    assert float(overdue.get_attribute("data-area-km2")) > 0
    # one on time: the region for its next expected surfacing
    due = page.locator('[data-role="prediction"][data-drifter-id="ontime-2"]')
    assert "overdue" not in due.get_attribute("class").split()
    got = datetime.fromisoformat(due.get_attribute("data-time").replace("Z", "+00:00"))
    assert got == datetime.fromisoformat(ahead["due_at"].replace("Z", "+00:00"))
    # the path is drawn from the region's polygon
    r = httpx.get(f"{base}/drifters/ontime-2/prediction", params={"at": ahead["due_at"]}, headers=admin, timeout=60)
    (r90,) = [g for g in r.json()["predictions"][0]["regions"] if g["level"] == 0.9]
    assert due.get_attribute("d").count("M") == sum(len(poly) for poly in r90["polygon"]["coordinates"])

    # overdue drifters marked on the map and in the list, with the time the region refers to
    marker = page.locator('[data-role="marker"][data-drifter-id="late-1"]')
    assert marker.get_attribute("data-overdue") == "true" and "overdue" in marker.get_attribute("class").split()
    assert page.locator('[data-role="marker"][data-drifter-id="ontime-2"]').get_attribute("data-overdue") == "false"
    item = page.locator('#drifter-list li[data-drifter-id="late-1"]')
    assert "overdue" in item.get_attribute("class").split()
    note = item.locator('[data-field="surfacing"]').inner_text()
    assert note.startswith("overdue since") and "90 % region at" in note
    on_time = page.locator('#drifter-list li[data-drifter-id="ontime-2"] [data-field="surfacing"]').inner_text()
    assert on_time.startswith("due ") and "90 % region at" in on_time
    page.screenshot(path=str(tmp_path / "dashboard_prediction.png"))
    assert not errors, errors
    page.close()
