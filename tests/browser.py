"""The tests' headless Chromium: :mod:`benchmarks.browser` (shared with the replay's screenshot)."""

from benchmarks.browser import BROWSERS, FLAGS, Page, find_browser, open_page

__all__ = ["BROWSERS", "FLAGS", "Page", "find_browser", "open_page"]
