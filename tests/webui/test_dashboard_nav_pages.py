"""The dashboard's navigation: on a phone every page link is in view under a top bar far shorter than
the 152 of 844 px it took, and on every page change focus lands on the page's heading, not <body>."""

from __future__ import annotations

import pytest
from playwright.sync_api import Browser, Page, ViewportSize

from tests.helpers.browser import (
    OPERATOR,
    LiveServer,
    Screenshots,
    check_watch,
    new_tablet_page,
    sign_in_as,
)

pytestmark = pytest.mark.browser

PHONE: ViewportSize = {"width": 390, "height": 844}
SMALL_PHONE: ViewportSize = {"width": 360, "height": 740}
TOP_BAR_MAX_PX = 112  # was 152 on a 390×844 phone (issue 19); one row plus the links' strip
MIN_TOUCH_PX = 44
PAGES = ["participants", "setup", "live", "review"]
# Each nav link: where it is, whether a tap at its centre reaches it, and the bar's height.
NAV_JS = """() => {
  const links = [...document.querySelectorAll('.mainnav a')].map((a) => {
    const r = a.getBoundingClientRect();
    const hit = document.elementFromPoint((r.left + r.right) / 2, (r.top + r.bottom) / 2);
    return {nav: a.dataset.nav, left: r.left, right: r.right, top: r.top, bottom: r.bottom, height: r.height,
            hit: Boolean(hit && hit.closest('a') === a)};
  });
  return {links, bar: document.querySelector('.topbar').getBoundingClientRect().height,
          vw: window.innerWidth, vh: window.innerHeight, scrollWidth: document.documentElement.scrollWidth};
}"""
FOCUS_JS = """() => {
  const el = document.activeElement;
  return {tag: el.tagName, text: el.textContent.trim(), tabindex: el.getAttribute('tabindex'),
          inView: document.getElementById('view').contains(el), title: document.title};
}"""


def nav_problems(page: Page) -> tuple[list[str], float]:
    box = page.evaluate(NAV_JS)
    problems = []
    if [link["nav"] for link in box["links"]] != PAGES:
        problems.append(f"links: {[link['nav'] for link in box['links']]}")
    for link in box["links"]:
        inside = 0 <= link["left"] and link["right"] <= box["vw"] and 0 <= link["top"] and link["bottom"] <= box["vh"]
        if not inside or not link["hit"] or link["height"] < MIN_TOUCH_PX:
            problems.append(f"{box['vw']} px: {link}")
    if box["scrollWidth"] > box["vw"]:
        problems.append(f"the page scrolls sideways ({box['scrollWidth']} > {box['vw']} px)")
    return problems, box["bar"]


def heading_has_focus(page: Page, heading: str) -> None:
    page.wait_for_function(
        "(h) => document.activeElement && /^H[12]$/.test(document.activeElement.tagName)"
        " && document.activeElement.textContent.trim().startsWith(h)",
        arg=heading,
    )
    focus = page.evaluate(FOCUS_JS)
    assert focus["inView"] and focus["tabindex"] == "-1", focus
    assert focus["title"] == f"{focus['text']} · ExoStride", focus


def test_phone_nav_shows_every_page_and_focus_lands_on_each_heading(
    browser: Browser, live_server: LiveServer, screenshots: Screenshots
) -> None:
    context, page, watch = new_tablet_page(browser, live_server.base_url, viewport=PHONE)
    try:
        sign_in_as(page, OPERATOR)
        heading_has_focus(page, "Participants")  # after sign-in, too
        problems, bar_px = nav_problems(page)
        assert not problems, problems
        assert bar_px <= TOP_BAR_MAX_PX, f"top bar {bar_px} px of {PHONE['height']}"
        screenshots(page, "nav_phone")
        page.tap("[data-nav='review']")  # the link the old phone bar hid
        page.wait_for_url("**/#/review")
        heading_has_focus(page, "Review sessions")
        assert page.get_attribute("[data-nav='review']", "aria-current") == "page"
        for nav, heading in (("setup", "New session"), ("participants", "Participants")):
            page.tap(f"[data-nav='{nav}']")
            heading_has_focus(page, heading)
        page.tap("#new-participant")
        heading_has_focus(page, "New participant")
        # Keyboard: Tab from the heading goes on into the page (its first field), not back to the top bar.
        page.keyboard.press("Tab")
        assert page.evaluate("document.activeElement.id") == "f-code"
        page.go_back()
        heading_has_focus(page, "Participants")
        # The narrowest phone, with the connection pill at its widest: still one row over the links.
        page.set_viewport_size(SMALL_PHONE)
        page.evaluate(
            "() => import('/js/connection.js').then((m) => m.setConnection('test', 'offline', 'Offline: server unreachable'))"
        )
        assert "Offline: server unreachable" in (page.text_content("#conn") or "")
        problems, bar_px = nav_problems(page)
        assert not problems, problems
        assert bar_px <= TOP_BAR_MAX_PX, f"top bar {bar_px} px at 360 px wide, offline"
        screenshots(page, "nav_small_phone_offline")
        assert not check_watch(watch), check_watch(watch)
    finally:
        context.close()
