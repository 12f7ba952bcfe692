"""Drives `boresight view` in a real headless Chromium (Debian's, through Playwright) for
tests/tests/view.rs, and prints what a person would see as one JSON object on stdout.

    view_check.py watch URL --uavs uav-1,uav-2 --screenshot out.png [--timeout-s 90]
        waits for every UAV's row, follows the states shown until all say "converged",
        measures the rate of live updates, opens a vehicle's history plot, screenshots.
    view_check.py table URL --expect N
        the table's cells as shown, once N rows are listed.

Every wait is bounded; a timeout is reported in the JSON (the Rust test judges).
"""

import argparse
import json
import os
import sys
import time

from playwright.sync_api import sync_playwright

CHROMIUM = os.environ.get("BORESIGHT_CHROMIUM", "/usr/bin/chromium")

READ_TABLE = """() => [...document.querySelectorAll('#fleet tbody tr')].map(tr => {
  const cells = {};
  for (const td of tr.querySelectorAll('td')) cells[td.dataset.col] = td.textContent;
  return {id: tr.dataset.id, state: tr.dataset.state, hidden: tr.hidden, cells};
})"""


def browser_page(p, url):
    browser = p.chromium.launch(
        executable_path=CHROMIUM,
        headless=True,
        # root in CI: Chromium's sandbox needs user namespaces it may not have
        args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"],
    )
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.goto(url, timeout=15_000)
    return browser, page, errors


def watch(args):
    uavs = args.uavs.split(",")
    out = {"timeout": False}
    start = time.monotonic()
    with sync_playwright() as p:
        browser, page, errors = browser_page(p, args.url)
        selector = ",".join(f'#fleet tbody tr[data-id="{u}"]' for u in uavs)
        try:
            page.wait_for_function(
                f"() => document.querySelectorAll('{selector}').length === {len(uavs)}",
                timeout=args.timeout_s * 1000,
            )
        except Exception as e:  # noqa: BLE001 - reported, judged by the test
            out["timeout"] = f"rows: {e}"
        out["rows_listed_after_s"] = time.monotonic() - start

        # Live updates: fleet events received over 3 s while the swarm flies.
        e0 = page.evaluate("() => window.boresightView.events")
        time.sleep(3.0)
        e1 = page.evaluate("() => window.boresightView.events")
        out["events_per_s"] = (e1 - e0) / 3.0

        # The states as shown, until every UAV says converged.
        seen = {u: [] for u in uavs}
        deadline = start + args.timeout_s
        while True:
            rows = {r["id"]: r for r in page.evaluate(READ_TABLE)}
            for u in uavs:
                s = rows.get(u, {}).get("state")
                if s and (not seen[u] or seen[u][-1] != s):
                    seen[u].append(s)
            if all(rows.get(u, {}).get("state") == "converged" for u in uavs):
                out["all_converged_after_s"] = time.monotonic() - start
                break
            if time.monotonic() > deadline:
                out["timeout"] = "convergence"
                break
            time.sleep(0.5)
        out["states_seen"] = seen

        # A row's click opens its history plot.
        page.click(f'#fleet tbody tr[data-id="{uavs[0]}"]')
        try:
            page.wait_for_function(
                "() => document.querySelectorAll('#plot path.series').length >= 6",
                timeout=10_000,
            )
        except Exception as e:  # noqa: BLE001
            out["timeout"] = f"plot: {e}"
        out["plot_series"] = page.evaluate(
            "() => [...document.querySelectorAll('#plot path.series')].map(p => "
            "[p.dataset.panel, p.dataset.axis, p.getAttribute('d').split('L').length])"
        )
        out["plot_title"] = page.inner_text("#plot-title")
        out["plot_time_ticks"] = page.evaluate(
            "() => [...document.querySelectorAll('#plot text.plot-tick')].map(t => t.textContent)"
        )
        out["plot_converge_lines"] = page.evaluate(
            "() => [...document.querySelectorAll('#plot line.converge-line')].map(l => "
            "Number(l.dataset.sigmaDeg))"
        )
        out["plot_panel_labels"] = page.evaluate(
            "() => [...document.querySelectorAll('#plot text[data-panel]')].map(t => t.textContent)"
        )
        time.sleep(0.5)
        out["map_drawn"] = int(page.get_attribute("#map", "data-drawn") or 0)
        out["scale_bar_m"] = float(page.get_attribute("#map", "data-scale-bar-m") or 0)
        out["map_trails"] = int(page.get_attribute("#map", "data-trails") or 0)
        out["aggregates_text"] = page.inner_text("#aggregates")
        out["flight_text"] = page.inner_text("#agg-flight")
        out["connection"] = page.inner_text("#conn")
        # The filter box narrows the table; the map keeps every vehicle and its scale,
        # also while the filter is half typed.
        page.fill("#filter", args.filter[:1])
        time.sleep(0.3)
        out["map_drawn_partial_filter"] = int(page.get_attribute("#map", "data-drawn") or 0)
        page.fill("#filter", args.filter)
        time.sleep(0.3)
        out["filtered_visible"] = [
            r["id"] for r in page.evaluate(READ_TABLE) if not r["hidden"]
        ]
        out["map_drawn_filtered"] = int(page.get_attribute("#map", "data-drawn") or 0)
        out["map_matching_filtered"] = int(page.get_attribute("#map", "data-matching") or 0)
        out["scale_bar_m_filtered"] = float(
            page.get_attribute("#map", "data-scale-bar-m") or 0
        )
        page.fill("#filter", "")
        # Sorting by σ yaw, descending (two clicks).
        page.click('#fleet th[data-key="sigma_yaw_deg"]')
        page.click('#fleet th[data-key="sigma_yaw_deg"]')
        time.sleep(0.3)
        out["sorted_by_sigma_yaw_desc"] = [r["id"] for r in page.evaluate(READ_TABLE)]
        out["table"] = page.evaluate(READ_TABLE)
        page.click('#fleet th[data-key="id"]')
        time.sleep(0.3)
        page.screenshot(path=args.screenshot, full_page=True)
        out["screenshot"] = args.screenshot
        out["page_errors"] = errors
        browser.close()
    json.dump(out, sys.stdout)


def table(args):
    out = {"timeout": False}
    with sync_playwright() as p:
        browser, page, errors = browser_page(p, args.url)
        try:
            page.wait_for_function(
                f"() => document.querySelectorAll('#fleet tbody tr').length >= {args.expect}",
                timeout=20_000,
            )
        except Exception as e:  # noqa: BLE001
            out["timeout"] = str(e)
        # One more live event, so that the values are the newest.
        n = page.evaluate("() => window.boresightView.events")
        try:
            page.wait_for_function(
                f"() => window.boresightView.events > {n}", timeout=5_000
            )
        except Exception as e:  # noqa: BLE001
            out["timeout"] = str(e)
        out["table"] = page.evaluate(READ_TABLE)
        out["page_errors"] = errors
        browser.close()
    json.dump(out, sys.stdout)


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="mode", required=True)
    w = sub.add_parser("watch")
    w.add_argument("url")
    w.add_argument("--uavs", required=True)
    w.add_argument("--screenshot", required=True)
    w.add_argument("--timeout-s", type=float, default=90.0)
    w.add_argument("--filter", default="ugv-1")
    t = sub.add_parser("table")
    t.add_argument("url")
    t.add_argument("--expect", type=int, required=True)
    args = ap.parse_args()
    {"watch": watch, "table": table}[args.mode](args)


if __name__ == "__main__":
    main()
