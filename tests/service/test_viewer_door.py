"""The viewer behind the service's door (real ``servoplan serve`` with the viewer, an API key, a real HTTP and
websocket client): without the key nobody opens the page or its websocket (the only channel the viewer's
buttons use), viser itself is not reachable from outside loopback, and with the key the page and the live
websocket pass through ``/viewer/``."""

from __future__ import annotations

import asyncio
import socket

import httpx
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from tests.service.conftest import Server, free_port

KEY = "viewer-door-key-for-tests"
#: the subprotocol the viser client offers (its version): the proxy must hand it through
VISER_PROTOCOL = f"viser-v{__import__('viser').__version__}"


@pytest.fixture(scope="module")
def door(tmp_path_factory):
    port = free_port()
    # ask for the viewer on every interface: with a key it must still listen on loopback only
    srv = Server(tmp_path_factory.mktemp("door"), workers=1, viewer=True,
                 env={"SERVOPLAN_API_KEY": KEY, "SERVOPLAN_VIEWER_PORT": str(port),
                      "SERVOPLAN_VIEWER_HOST": "0.0.0.0"}).start()
    srv.viser_port = port
    yield srv
    srv.stop()


def _outside_address() -> str | None:
    """This machine's address on its default route (no packet is sent), or None without one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))
            addr = s.getsockname()[0]
        except OSError:
            return None
    return None if addr.startswith("127.") else addr


def _ws_url(srv: Server, path: str = "/viewer") -> str:
    return srv.url.replace("http://", "ws://") + path


async def _first_message(url: str, **kw) -> bytes | str:
    async with connect(url, subprotocols=[VISER_PROTOCOL], open_timeout=20, **kw) as ws:
        assert ws.subprotocol == VISER_PROTOCOL
        return await asyncio.wait_for(ws.recv(), timeout=30)


def test_without_the_key_the_page_is_refused(door):
    with httpx.Client(base_url=door.url, timeout=30) as c:
        assert c.get("/health").json()["viewer"] == "/viewer/"
        for path in ("/viewer", "/viewer/", "/viewer/index.html", "/viewer/?key=wrong-key-123"):
            for headers in ({}, {"Authorization": "Bearer wrong-key-123"}, {"Cookie": "servoplan_viewer=forged"}):
                r = c.get(path, headers=headers, follow_redirects=False)
                assert r.status_code == 401, (path, headers, r.status_code)
                assert r.json()["status"] == "UNAUTHORIZED" and b"<html" not in r.content


def test_without_the_key_the_websocket_is_refused(door):
    for headers in ({}, {"Authorization": "Bearer wrong-key-123"}, {"Cookie": "servoplan_viewer=forged"}):
        for path in ("/viewer", "/viewer/", "/viewer?key=wrong-key-123"):
            with pytest.raises(InvalidStatus) as err:
                asyncio.run(_first_message(_ws_url(door, path), additional_headers=headers))
            assert err.value.response.status_code == 403, (path, headers)


def test_viser_listens_on_loopback_only(door):
    with socket.create_connection(("127.0.0.1", door.viser_port), timeout=5):
        pass  # the service's own proxy reaches it
    outside = _outside_address()
    if outside is None:
        pytest.skip("this machine has no non-loopback address to try")
    with pytest.raises(OSError), socket.create_connection((outside, door.viser_port), timeout=5):
        pass


def test_with_the_key_the_page_and_websocket_pass_through(door):
    with httpx.Client(base_url=door.url, timeout=60) as c:
        r = c.get("/viewer/", headers={"Authorization": f"Bearer {KEY}"})
        assert r.status_code == 200 and b"<html" in r.content.lower()
        # a browser: ?key= once -> cookie + redirect to the address without the key, then the cookie alone
        r = c.get(f"/viewer/?key={KEY}", follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/viewer/"
        cookie = r.cookies.get("servoplan_viewer")
        assert cookie and KEY not in cookie and "httponly" in r.headers["set-cookie"].lower()
        page = httpx.get(door.url + "/viewer/", cookies={"servoplan_viewer": cookie}, timeout=60)
        assert page.status_code == 200 and b"<html" in page.content.lower()
    # the live viewer's websocket: viser's first messages arrive through the proxy, by header or by cookie
    assert asyncio.run(_first_message(_ws_url(door), additional_headers={"Authorization": f"Bearer {KEY}"}))
    assert asyncio.run(_first_message(_ws_url(door), additional_headers={"Cookie": f"servoplan_viewer={cookie}"}))


CHROMIUM = "/usr/lib/chromium/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-dev-shm-usage"]


def test_a_browser_needs_the_key_and_then_plans_through_the_viewer(door):
    """Real headless Chromium: without the key a 401 and no viewer; with ``?key=`` the page loads, its
    websocket connects through the service, and the Plan button plans."""
    sync_api = pytest.importorskip("playwright.sync_api")
    import os

    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} missing (apt-get install chromium)")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        try:
            page = browser.new_context(viewport={"width": 900, "height": 700}).new_page()
            sockets: list[str] = []
            page.on("websocket", lambda ws: sockets.append(ws.url))
            r = page.goto(door.url + "/viewer/")
            assert r is not None and r.status == 401 and page.get_by_role("button", name="Plan").count() == 0
            r = page.goto(door.url + f"/viewer/?key={KEY}")
            assert r is not None and r.status == 200 and r.url == door.url + "/viewer/"  # key gone from the URL
            assert "key=" not in page.url
            plan = page.get_by_role("button", name="Plan")
            plan.wait_for(timeout=60_000)  # the GUI arrives over the websocket: it passed through the door
            assert sockets and all(u.startswith(door.url.replace("http", "ws") + "/viewer") for u in sockets)
            plan.click(no_wait_after=True)  # viser rewrites its address (?websocket=...): no navigation to wait for
            page.get_by_text("SUCCESS", exact=False).first.wait_for(timeout=90_000)
        finally:
            browser.close()
