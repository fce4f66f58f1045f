"""The dashboard end to end in headless Chromium: the real service on 127.0.0.1 (a subprocess, a
scratch SQLite database), a simulated log posted over HTTP, the page loaded and clicked.

Needs Debian's ``chromium`` (``apt-get install chromium chromium-driver``) and the ``playwright``
Python package (its own browser downloads are never used); skips without them. The
screenshots of the docs are taken by docs/service_examples.py, from the documented session.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.storage.engine import make_engine, make_sessionmaker
from service.storage.keys import create_key
from tests.support.browser import CHROMIUM_ARGS, VIEWPORT, chromium_path
from tests.support.localserver import LocalService, running_service, scratch_database

TIMEOUT_MS = 30_000


@pytest.fixture(scope="module")
def browser_context(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    executable = chromium_path()
    if executable is None:
        pytest.skip("Chromium not found (apt-get install chromium chromium-driver, or set DRIFTLOC_CHROMIUM)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright Python package is not installed")
    with sync_api.sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=executable,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport=VIEWPORT,
        )
        try:
            yield context
        finally:
            context.close()


@dataclass(frozen=True)
class Live:
    service: LocalService
    admin: dict[str, str]  #: Authorization header of the admin key the first start printed
    operator_key: str


@contextmanager
def live(model_dir: Path, tmp: Path, **env: str) -> Iterator[Live]:
    """The service as operators run it (its first start prints an admin key) on a scratch
    database in ``tmp``, with the models of ``model_dir`` and the settings ``env`` added; an
    operator key for the page."""
    with scratch_database(None, tmp) as url:
        environ = {
            **os.environ,
            "DRIFTLOC_DATABASE_URL": url,
            "DRIFTLOC_MODEL_DIR": str(model_dir),
            "DRIFTLOC_BOOTSTRAP_SAMPLE": "true",
            **env,
        }
        with running_service(environ, cwd=tmp) as service:
            admin = service.bootstrap_key()
            assert admin, service.stderr()
            engine = make_engine(url, pool_size=1)
            with make_sessionmaker(engine)() as session:
                operator = create_key(session, "operator", name="dashboard test").key
            engine.dispose()
            yield Live(service, {"Authorization": f"Bearer {admin}"}, operator)


@pytest.fixture(scope="module")
def live_service(settings, app, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    """:func:`live` with the sample model already built by the ``app`` fixture."""
    with live(settings.model_dir, tmp_path_factory.mktemp("dashboard")) as service:
        yield service


def save_screenshot(page: Any, path: Path) -> None:
    """Save the page under the test's tmp dir (docs/service_examples.py takes the docs' own)."""
    page.screenshot(path=str(path))
    assert path.stat().st_size > 10_000


def cells_of(base: str, posted: dict[str, Any], headers: dict[str, str]) -> list[dict[str, Any]]:
    return httpx.get(f"{base}/models/{posted['model_id']}/cells", headers=headers, timeout=30).json()["features"]


def test_dashboard_shows_the_fleet_and_a_drifters_panel(browser_context, live_service, make_log, tmp_path):
    base = live_service.service.base_url
    admin = live_service.admin
    drifter = "drifter-7"
    log = make_log(7, steps=40)
    r = httpx.post(f"{base}/drifters/{drifter}/logs", json=log.model_dump(mode="json"), headers=admin, timeout=60)
    assert r.status_code == 201, r.text
    posted = r.json()
    second = make_log(8, steps=25, log_id="dive-2")
    r = httpx.post(f"{base}/drifters/glider-3/logs", json=second.model_dump(mode="json"), headers=admin, timeout=60)
    assert r.status_code == 201
    track = httpx.get(f"{base}/drifters/{drifter}/track", headers=admin).json()

    page = browser_context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    outside: list[str] = []
    api_headers: list[dict[str, str]] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
    page.on("request", lambda req: api_headers.append(req.headers) if "/drifters" in req.url else None)

    def only_loopback(route: Any) -> None:
        if route.request.url.startswith(base):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    page.route("**/*", only_loopback)
    page.goto(f"{base}/")
    # the page itself is open, its data is not: it asks for a key, and sends the one entered
    page.wait_for_selector('body[data-state="needs-key"]')
    api_headers.clear()
    page.fill("#api-key", live_service.operator_key)
    page.click('#key-form button[type="submit"]')
    page.wait_for_selector('body[data-state="ready"]')
    bearer = f"Bearer {live_service.operator_key}"
    assert api_headers and all(h.get("authorization") == bearer for h in api_headers)
    assert page.evaluate("sessionStorage.getItem('driftloc.apiKey')") == live_service.operator_key

    # the model selector offers the registered model; its regions are drawn, the coastline
    # (excluded cells) among them
    assert page.input_value("#model-window") == posted["model_id"]
    assert page.input_value("#model-depth") == "0"
    regions = httpx.get(f"{base}/models/{posted['model_id']}/regions", headers=admin).json()
    labels = page.eval_on_selector_all('[data-role="region"]', "els => els.map(e => e.dataset.label)")
    assert labels == [f["properties"]["label"] for f in regions["features"]] and "excluded" in labels

    # the drifter's marker, track (one segment per step) and credible region
    marker = page.locator(f'[data-role="marker"][data-drifter-id="{drifter}"]')
    assert marker.is_visible()
    line = page.locator(f'[data-role="track"][data-drifter-id="{drifter}"]')
    assert line.get_attribute("data-points") == str(len(track["properties"]["datetimes"])) == "41"
    assert line.locator("line.segment").count() == 40
    # one line per log (a single log here: one run holding every point)
    runs = line.locator('[data-role="log-run"]')
    assert runs.count() == 1 and runs.get_attribute("data-log-id") == log.log_id
    assert runs.get_attribute("data-points") == "41"
    assert page.locator(f'[data-role="credible"][data-drifter-id="{drifter}"]').count() == 1
    assert page.locator('[data-role="marker"]').count() == 2

    marker.click()
    panel = page.locator(f'#panel[data-state="ready"][data-drifter-id="{drifter}"]')
    panel.wait_for()
    assert panel.locator(f'tr[data-log-id="{log.log_id}"]').count() == 1
    assert panel.locator('[data-field="region"]').inner_text().startswith(posted["region"]["label"])
    # the sample's ocean is west of Greenwich: written "° W", never as a negative east
    last_lon = track["geometry"]["coordinates"][-1][0]
    assert last_lon < 0
    assert panel.locator('[data-field="cursor-position"]').inner_text().endswith(f"{-last_lon:.4f}° W")
    for label, p in posted["region"]["absorption"].items():
        assert panel.locator(f'[data-attractor="{label}"]').inner_text().endswith(f"{100 * p:.1f} %")
    if not posted["region"]["absorption"]:  # open edges, no attractor (the sample): said, not an empty list
        assert panel.get_by_text("the model has no attractors").count() == 1
    assert panel.locator('[data-field="cursor-time"]').inner_text() == track["properties"]["datetimes"][-1].replace(
        "T", " "
    )

    # the time slider moves the cursor and its credible region along the track
    page.locator("#time-slider").fill("0")
    assert page.locator('[data-role="cursor"]').get_attribute("data-index") == "0"
    assert panel.locator('[data-field="cursor-time"]').inner_text() == track["properties"]["datetimes"][0].replace(
        "T", " "
    )
    assert line.locator("line.segment.future").count() == 40
    page.locator("#time-slider").fill("30")
    assert line.locator("line.segment.future").count() == 10
    page.locator("#time-slider").fill("40")

    save_screenshot(page, tmp_path / "dashboard.png")

    # shading the cells by their probability of ending in an attractor, or (open edges: the
    # sample's box drains and has none) of leaving the domain
    options = page.eval_on_selector_all("#shade option", "os => os.map(o => o.value)")
    shade = "B_1" if "B_1" in options else "outside"
    assert shade in options
    page.select_option("#shade", shade)
    page.wait_for_function(f"document.querySelectorAll('[data-role=cell]').length === {len(cells_of(base, posted, admin))}")
    legend = "P(end in B_1)" if shade == "B_1" else "P(leave the domain)"
    assert page.locator("#legend .legend-row", has_text=legend).count() == 1
    save_screenshot(page, tmp_path / "dashboard_absorption.png")

    # a wrong key is refused (401) and the page asks for a key again
    page.fill("#api-key", "dlk_000000000000_" + "x" * 43)
    page.click('#key-form button[type="submit"]')
    page.wait_for_selector('body[data-state="needs-key"]')
    errors[:] = [e for e in errors if "401" not in e]  # the browser logs the refused requests

    assert not errors, errors
    assert not outside, f"the page tried to load from outside: {outside}"
    page.close()


def test_dashboard_marks_a_track_that_left_the_domain_and_a_held_one(browser_context, live_service, make_log, sample_model):
    """Issue 14: a track whose most likely path leaves ends there, drawn dashed into the outside
    state with its marker flagged and the panel saying when; a log past its model's time is
    drawn dashed where the model was held and the panel says from when."""
    from driftloc.log import CompassLog

    base, admin = live_service.service.base_url, live_service.admin
    chain = sample_model.chain
    cell = int(next(c for c in range(chain.n) if chain.exit_probability(0)[c] == 1.0))
    leaving = CompassLog(
        log_id="leaves", depth_m=chain.depth, start_time=sample_model.meta.valid_from, interval_s=chain.dt,
        start={"lat": float(chain.grid.lat[cell]), "lon": float(chain.grid.lon[cell])}, compass="N S",
    )
    late = make_log(304, steps=6, log_id="late")  # 3 days on a model whose one record stands for a day
    posted = {}
    for drifter, log in (("left-1", leaving), ("held-1", late)):
        r = httpx.post(f"{base}/drifters/{drifter}/logs", json=log.model_dump(mode="json"), headers=admin, timeout=60)
        assert r.status_code == 201, r.text
        posted[drifter] = r.json()
    assert posted["left-1"]["left_domain_at"] and posted["held-1"]["held_from"]

    page = browser_context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"{base}/")
    page.wait_for_selector('body[data-state="needs-key"]')
    page.fill("#api-key", live_service.operator_key)
    page.click('#key-form button[type="submit"]')
    page.wait_for_selector('body[data-state="ready"]')

    left = page.locator('[data-role="track"][data-drifter-id="left-1"]')
    assert left.locator("line.segment.outside").count() == 2  # both steps end outside
    marker = page.locator('[data-role="marker"][data-drifter-id="left-1"]')
    assert marker.get_attribute("data-outside") == "true" and "left-domain" in marker.get_attribute("class")
    marker.click()
    panel = page.locator('#panel[data-state="ready"][data-drifter-id="left-1"]')
    panel.wait_for()
    assert panel.locator('[data-field="left-domain"]').inner_text().startswith(
        posted["left-1"]["left_domain_at"].replace("T", " ")
    )
    assert panel.locator('[data-field="cursor-log"]').inner_text().endswith("outside the domain")

    held = page.locator('[data-role="track"][data-drifter-id="held-1"]')
    assert held.locator("line.segment.held").count() == 4 and held.locator("line.segment.outside").count() == 0
    page.locator('[data-role="marker"][data-drifter-id="held-1"]').click()
    panel = page.locator('#panel[data-state="ready"][data-drifter-id="held-1"]')
    panel.wait_for()
    assert panel.locator('[data-field="held"]').inner_text() == "late from " + posted["held-1"]["held_from"].replace(
        "T", " "
    )
    assert panel.locator('[data-field="left-domain"]').count() == 0
    assert panel.locator('[data-field="cursor-held"]').count() == 1
    assert errors == []
