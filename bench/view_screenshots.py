"""Screenshots of the plan page for the README: a live service, headless Chromium (Playwright).

Plans the 100 km wet example and the regional journey on a live `eetc serve` (API key on),
opens each plan's page, enters the key, moves the train and writes a PNG of the page; for the wet
example also one after "rail turns wet ahead" at km 60 (both plans drawn).

Usage: python bench/view_screenshots.py [--out docs] [--chromium /usr/bin/chromium]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import httpx
from live_server import ROOT, live_server

KEY = "readme-screenshots"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SHOTS = (
    # example, file, train position (m), re-plan wet ahead
    ("line_100km_wet.json", "view_line_100km_wet.png", 27_800.0, False),
    ("journey_regional_60km.json", "view_journey_regional_60km.png", 17_000.0, False),
    ("line_100km_wet.json", "view_line_100km_wet_replan.png", 60_000.0, True),
)


def main() -> None:
    from playwright.sync_api import sync_playwright

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs"))
    parser.add_argument("--chromium", default="/usr/bin/chromium")
    args = parser.parse_args()
    out = Path(args.out)
    with live_server(env={"EETC_API_KEY": KEY}) as server, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=args.chromium, headless=True, args=FLAGS)
        for example, name, position_m, wet in SHOTS:
            body = json.loads((ROOT / "service" / "examples" / example).read_text())
            plan = httpx.post(
                f"{server.url}/plan", json=body, headers={"X-API-Key": KEY}, timeout=60
            ).json()
            page = browser.new_page(viewport={"width": 1500, "height": 1000})
            page.goto(f"{server.url}/view/{plan['plan_id']}")
            page.fill("#key-input", KEY)
            page.click("#key-form button")
            page.wait_for_selector("#status[data-state=ready]", timeout=30_000)
            page.eval_on_selector(
                "#position",
                "(e, x) => { e.value = String(x); e.dispatchEvent(new Event('input')); }",
                position_m,
            )
            if wet:
                page.click("#wet")
                page.wait_for_selector("#replan-id[data-plan-id]", timeout=30_000)
            page.wait_for_timeout(500)
            page.screenshot(
                path=str(out / name), clip={"x": 0, "y": 0, "width": 1500, "height": 1000}
            )
            print(f"wrote {out / name}: {len(plan['advice'])} advice lines")
            page.close()
        browser.close()


if __name__ == "__main__":
    main()
