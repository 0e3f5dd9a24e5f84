"""Headless Chromium (Debian's package) driven by Playwright, for tests of what a browser shows.

Playwright's own browser download is never used: ``executable_path`` points at Debian's
``chromium``, with the flags that keep it off the internet (see docs/ARCHITECTURE facts) and a
fresh profile per launch. The Rerun web viewer is one canvas, so the page is read through the
viewer's JS handle: ``window._handle`` appears when the app has started and
``save_recording()`` returns the recording it holds as ``.rrd`` bytes.
"""

from __future__ import annotations

import base64
import shutil
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import pytest

#: Debian's chromium package: the real binary first, then its wrapper script (which execs it).
CHROMIUM_CANDIDATES = ("/usr/lib/chromium/chromium", "/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run"]
LOOPBACK = {"127.0.0.1", "localhost", "::1", "[::1]"}


def chromium_or_skip() -> str:
    """The path of Debian's chromium and an importable Playwright, or skip with one reason."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("the playwright package is not installed (pip install -e '.[test]')")
    for cand in CHROMIUM_CANDIDATES:
        if Path(cand).is_file():
            return cand
    found = shutil.which("chromium")
    if found:
        return found
    pytest.skip("Debian's chromium is not installed (apt-get install -y chromium; .ci/run does)")


def _external(url: str) -> bool:
    host = urlsplit(url).hostname or ""
    return bool(host) and host not in LOOPBACK and not url.startswith(("data:", "blob:"))


@dataclass
class Console:
    """What the page reported: console errors, uncaught exceptions and failed requests."""

    errors: list[tuple[str, str]] = field(default_factory=list)   # (text, source url)
    page_errors: list[str] = field(default_factory=list)
    failed_requests: list[str] = field(default_factory=list)

    def unexpected(self) -> list[str]:
        """Every error except those of the viewer's own internet fetches (fonts, analytics,
        examples, release check): a failed load of a non-loopback URL, and as many generic
        "Failed to fetch" errors as there were such failed requests."""
        external = [u for u in self.failed_requests if _external(u)]
        budget = len(external)
        bad = [f"page error: {e}" for e in self.page_errors]
        bad += [f"request failed: {u}" for u in self.failed_requests if not _external(u)]
        for text, source in self.errors:
            if text.startswith("Failed to load resource") and _external(source):
                continue
            if text.startswith("TypeError: Failed to fetch") and budget > 0:
                budget -= 1
                continue
            bad.append(f"console error: {text.splitlines()[0]} ({source})")
        return bad


class ViewerPage:
    """One page of the Rerun web viewer."""

    def __init__(self, page) -> None:
        self.page = page
        self.console = Console()
        page.on("console", self._on_console)
        page.on("pageerror", lambda exc: self.console.page_errors.append(str(exc)))
        page.on("requestfailed", lambda req: self.console.failed_requests.append(req.url))

    def _on_console(self, msg) -> None:
        if msg.type == "error":
            self.console.errors.append((msg.text, (msg.location or {}).get("url", "")))

    def wait_started(self, timeout_s: float = 90.0) -> float:
        """Wait for the viewer app's JS handle; return the seconds it took."""
        t0 = time.monotonic()
        self.page.wait_for_function("() => window._handle != null", timeout=timeout_s * 1000)
        return time.monotonic() - t0

    def saved_recording(self) -> bytes | None:
        """The recording the viewer holds, as ``.rrd`` bytes (``None`` while it holds none)."""
        # Base64 across the bridge: a JSON list of every byte is ~4x larger and slow to move.
        data = self.page.evaluate("""async () => {
            let b;
            try { b = await window._handle.save_recording(); } catch (e) { return null; }
            if (!b) return null;
            let s = "";
            for (let i = 0; i < b.length; i += 0x8000) {
                s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));
            }
            return btoa(s);
        }""")
        return None if data is None else base64.b64decode(data)

    def wait_entities(self, expected: set[str], workdir: Path, timeout_s: float = 60.0,
                      ) -> set[str]:
        """Poll the viewer's copy until its entity paths include ``expected`` (the copy is
        compacted, so entity sets are compared, not chunks); return the last set seen."""
        from net.telemetry import read_entity_paths

        deadline = time.monotonic() + timeout_s
        seen: set[str] = set()
        k = 0
        while time.monotonic() < deadline:
            data = self.saved_recording()
            if data:
                k += 1
                path = workdir / f"viewer-copy-{k}.rrd"
                path.write_bytes(data)
                seen = read_entity_paths(path, static=True)
                if expected <= seen:
                    return seen
            time.sleep(1.0)
        return seen

    def screenshot(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.page.screenshot(path=str(path))
        return path


@contextmanager
def viewer_page(url: str, *, width: int = 1400, height: int = 900):
    """Debian's headless chromium on ``url`` (fresh profile); yields a :class:`ViewerPage`."""
    exe = chromium_or_skip()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="cathlab-chromium-") as profile, sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(profile, executable_path=exe,
                                                    args=CHROMIUM_FLAGS, headless=True,
                                                    viewport={"width": width, "height": height})
        try:
            page = ViewerPage(ctx.new_page())
            page.page.goto(url)
            yield page
        finally:
            ctx.close()
