"""The documentation site as a reader opens it: from disk, in a browser, with no server.

    python docs/check_site.py SCREENSHOT_DIR [--site DIR] [--no-build]

builds the site strictly (``mkdocs build --strict``, into a temporary folder unless ``--site``),
opens its ``index.html`` from ``file://`` in headless Chromium (Debian's ``chromium``), and checks:

* every navigation link of the home page names a page file (``.html``), none a folder, which
  from disk would open the browser's directory listing;
* following the navigation link to Getting started lands on that page (its title and heading),
  not on an "Index of ..." listing;
* a search for a word of the guides shows results (material's search, which from ``file://``
  works only with the ``offline`` plugin's inlined index);
* on the case-file reference no key in the first column of a table is broken over two lines;
* no script error on either page.

It writes ``home.png`` and ``case-file-reference.png`` into SCREENSHOT_DIR. Exit 0 when every
check passes, 1 when one fails (each failure printed), 2 when Chromium or mkdocs is missing.

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: JSON
messages separated by NUL bytes on file descriptors 3 and 4), so no Python package beyond the
standard library is needed. tests/test_site.py runs the same checks.
"""

from __future__ import annotations

import argparse
import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--remote-debugging-pipe"]
# a laptop window: the navigation sidebar shows, and the reference tables are tight
VIEWPORT = {"width": 1280, "height": 900}
SEARCH_WORD = "selector"
NAV_PAGE = "guides/getting-started.html"
NAV_HEADING = "Getting started"
TIMEOUT = 60.0  # s, for any one wait on the browser


class SiteCheckError(RuntimeError):
    """The browser could not be driven (not a failed check: those are listed by ``check_site``)."""


def find_chromium() -> str | None:
    """The Chromium executable, from $CHROMIUM or the PATH; None when there is none."""
    if os.environ.get("CHROMIUM"):
        return os.environ["CHROMIUM"]
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


def build_site(site_dir: Path) -> None:
    """``mkdocs build --strict`` into ``site_dir``; raises with mkdocs' output when it fails."""
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site_dir)],
                          cwd=ROOT, capture_output=True, text=True, env=env, timeout=900)
    if done.returncode != 0:
        raise SiteCheckError("mkdocs build --strict failed:\n" + done.stdout + done.stderr)


class Browser:
    """Headless Chromium on a DevTools pipe: one page (target), commands and events."""

    def __init__(self, executable: str):
        self.profile = tempfile.mkdtemp(prefix="deto-site-check-")
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()

        def child_fds():  # the protocol's fixed descriptors: 3 reads commands, 4 writes answers
            # moved above 10 first: a pipe's end may itself be 3 or 4, and dup2 onto itself
            # would leave it close-on-exec
            reads, writes = (fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (to_browser_r, from_browser_w))
            os.dup2(reads, 3)
            os.dup2(writes, 4)

        self.process = subprocess.Popen(
            [executable, *CHROMIUM_FLAGS, f"--user-data-dir={self.profile}", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self._log(),
            preexec_fn=child_fds, close_fds=False)  # keep 3 and 4; the pipes' own ends close on exec
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict] = []
        self.session = None
        target = self.command("Target.createTarget", {"url": "about:blank"}, session=False)["targetId"]
        self.session = self.command("Target.attachToTarget", {"targetId": target, "flatten": True},
                                    session=False)["sessionId"]
        for domain in ("Page.enable", "Runtime.enable"):
            self.command(domain)
        self.command("Emulation.setDeviceMetricsOverride",
                     {**VIEWPORT, "deviceScaleFactor": 1, "mobile": False})

    def _log(self):
        """Chromium's own messages, kept in the profile folder for an error report."""
        self.log_path = Path(self.profile) / "chromium.log"
        return open(self.log_path, "wb")

    def log_tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def _read_message(self, deadline: float) -> dict:
        while b"\0" not in self._buffer:
            if time.monotonic() > deadline:
                raise SiteCheckError("Chromium did not answer in time")
            if self.process.poll() is not None:
                raise SiteCheckError(f"Chromium exited (status {self.process.returncode}):\n{self.log_tail()}")
            ready, _, _ = select.select([self._from_browser], [], [], 0.5)
            if ready:
                chunk = os.read(self._from_browser, 1 << 20)
                if not chunk:
                    raise SiteCheckError("Chromium closed the DevTools pipe")
                self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def command(self, method: str, params: dict | None = None, session: bool = True) -> dict:
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}}
        if session and self.session:
            message["sessionId"] = self.session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + TIMEOUT
        while True:
            answer = self._read_message(deadline)
            if answer.get("id") == self._next_id:
                if "error" in answer:
                    raise SiteCheckError(f"{method}: {answer['error']}")
                return answer.get("result", {})
            self.events.append(answer)

    def wait_event(self, method: str, since: int) -> dict:
        """The first event ``method`` after the first ``since`` events seen."""
        deadline = time.monotonic() + TIMEOUT
        while True:
            for event in self.events[since:]:
                if event.get("method") == method:
                    return event
            since = len(self.events)
            self.events.append(self._read_message(deadline))

    def open(self, url: str) -> None:
        since = len(self.events)
        self.command("Page.navigate", {"url": url})
        self.wait_event("Page.loadEventFired", since)

    def evaluate(self, expression: str):
        result = self.command("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                                   "awaitPromise": True})
        if "exceptionDetails" in result:
            raise SiteCheckError(f"script failed: {expression[:80]}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 20.0):
        """Evaluate ``expression`` until it is truthy; its last value (falsy when it never was)."""
        deadline = time.monotonic() + timeout
        value = None
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.25)
        return value

    def screenshot(self, path: Path) -> None:
        data = self.command("Page.captureScreenshot", {"format": "png"})["data"]
        path.write_bytes(base64.b64decode(data))

    def script_errors(self) -> list[str]:
        """The uncaught exceptions and console errors seen so far."""
        out = []
        for event in self.events:
            if event.get("method") == "Runtime.exceptionThrown":
                details = event["params"]["exceptionDetails"]
                out.append(details.get("exception", {}).get("description") or details.get("text", ""))
            elif event.get("method") == "Runtime.consoleAPICalled" and event["params"].get("type") == "error":
                out.append(" ".join(str(a.get("value", a.get("description", ""))) for a in event["params"]["args"]))
        return out

    def close(self) -> None:
        try:
            self.command("Browser.close", session=False)
        except SiteCheckError:
            pass
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        os.close(self._to_browser)
        os.close(self._from_browser)
        shutil.rmtree(self.profile, ignore_errors=True)


# JavaScript run in the page --------------------------------------------------------------------

NAV_LINKS_JS = "[...document.querySelectorAll('nav.md-nav a.md-nav__link[href]')].map(a => a.getAttribute('href'))"
PAGE_STATE_JS = ("({href: location.href, title: document.title, "
                 "h1: (document.querySelector('article h1') || {}).textContent || '', "
                 "listing: document.body.innerText.startsWith('Index of')})")
CLICK_NAV_JS = ("(() => { const a = [...document.querySelectorAll('nav.md-nav a.md-nav__link[href]')]"
                ".find(a => a.textContent.trim() === '%s'); if (!a) return false; a.click(); return true; })()")
SEARCH_RESULTS_JS = "document.querySelectorAll('.md-search-result__item').length"
# keys whose code element wraps onto a second line box
BROKEN_KEYS_JS = ("[...document.querySelectorAll('article table td:first-child code')]"
                  ".filter(c => c.getClientRects().length > 1).map(c => c.textContent)")
KEY_COUNT_JS = "document.querySelectorAll('article .reference-keys td:first-child code').length"


def check_site(site: Path, screenshots: Path, chromium: str) -> list[str]:
    """The failed checks of the built site ``site`` (empty: all pass); writes the screenshots."""
    screenshots.mkdir(parents=True, exist_ok=True)
    failures: list[str] = []
    index = (site / "index.html").resolve()
    browser = Browser(chromium)
    try:
        browser.open(index.as_uri())
        browser.wait_for("document.readyState === 'complete'")
        links = browser.evaluate(NAV_LINKS_JS) or []
        if not links:
            failures.append("home page: no navigation links found")
        folders = [h for h in links if not h.startswith("#") and not h.split("#")[0].endswith(".html")]
        if folders:
            failures.append(f"navigation links to folders (a directory listing from disk): {folders[:5]}")
        browser.screenshot(screenshots / "home.png")

        browser.evaluate("document.querySelector('input.md-search__input').focus()")
        browser.command("Input.insertText", {"text": SEARCH_WORD})
        if not browser.wait_for(SEARCH_RESULTS_JS):
            failures.append(f"a search for {SEARCH_WORD!r} shows no result")

        browser.open(index.as_uri())

        since = len(browser.events)
        if not browser.evaluate(CLICK_NAV_JS % NAV_HEADING):
            failures.append(f"home page: no navigation link named {NAV_HEADING!r}")
        else:
            browser.wait_event("Page.loadEventFired", since)
            state = browser.evaluate(PAGE_STATE_JS)
            if state["listing"] or not state["href"].endswith(NAV_PAGE) or NAV_HEADING not in state["h1"]:
                failures.append(f"the navigation link to {NAV_PAGE} did not land on the page: {state}")


        browser.open((site / "reference" / "case-file.html").resolve().as_uri())
        browser.wait_for("document.readyState === 'complete'")
        if not browser.evaluate(KEY_COUNT_JS):
            failures.append("case-file reference: no key tables (.reference-keys) found")
        broken = browser.evaluate(BROKEN_KEYS_JS)
        if broken:
            failures.append(f"case-file reference: keys broken over two lines: {broken[:8]}")
        browser.screenshot(screenshots / "case-file-reference.png")

        errors = [e for e in browser.script_errors() if e]
        if errors:
            failures.append(f"script errors: {errors[:5]}")
    finally:
        browser.close()
    return failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("screenshots", type=Path, help="folder for home.png and case-file-reference.png")
    parser.add_argument("--site", type=Path, help="the built site (default: build it into a temporary folder)")
    parser.add_argument("--no-build", action="store_true", help="check --site as it is, without building")
    args = parser.parse_args(argv)
    chromium = find_chromium()
    if chromium is None:
        print("check_site: no Chromium (apt-get install chromium, or set $CHROMIUM)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="deto-site-") as tmp:
        site = args.site or Path(tmp) / "site"
        try:
            if not args.no_build:
                build_site(site)
            failures = check_site(site, args.screenshots, chromium)
        except SiteCheckError as error:
            print(f"check_site: {error}", file=sys.stderr)
            return 1
    for failure in failures:
        print(f"check_site: FAILED: {failure}")
    if not failures:
        print(f"check_site: the site works from disk; screenshots in {args.screenshots}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
