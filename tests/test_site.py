"""The documentation site opened from disk in a browser (docs/check_site.py): navigation links land
on pages, not directory listings; search works without a server; keys of the case-file reference
are never broken over two lines. Skips, saying why, where Chromium or mkdocs is missing.

The check functions are also run on a site spoiled on purpose (folder links, no offline search),
so that they are seen to fail.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest
from conftest import docs_script

ROOT = Path(__file__).resolve().parent.parent


def _check_site():
    return docs_script("check_site")


@pytest.fixture(scope="module")
def check():
    missing = [m for m in ("mkdocs", "material") if importlib.util.find_spec(m) is None]
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed (pip install -e \".[docs]\")")
    module = _check_site()
    if module.find_chromium() is None:
        pytest.skip("no Chromium for the browser check (apt-get install chromium, or set $CHROMIUM)")
    return module


@pytest.fixture(scope="module")
def site(check, tmp_path_factory):
    site = tmp_path_factory.mktemp("site") / "site"
    check.build_site(site)
    return site


def test_site_works_from_disk(check, site, tmp_path):
    shots = tmp_path / "shots"
    assert check.check_site(site, shots, check.find_chromium()) == []
    for name in ("home.png", "case-file-reference.png"):
        assert (shots / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_site_check_can_fail(check, site, tmp_path):
    """Links to folders (use_directory_urls) and no inlined search index: the check says both."""
    import shutil

    spoiled = tmp_path / "spoiled"
    shutil.copytree(site, spoiled)
    index = spoiled / "index.html"
    index.write_text(re.sub(r'href="guides/([a-z-]+)\.html"', r'href="guides/\1/"', index.read_text()))
    (spoiled / "search" / "search_index.js").write_text("")
    failures = check.check_site(spoiled, tmp_path / "shots", check.find_chromium())
    assert any("navigation links to folders" in f for f in failures), failures
    assert any("did not land on the page" in f for f in failures), failures
    assert any("search" in f and "no result" in f for f in failures), failures


def test_built_pages_load_nothing_from_the_network(site):
    """No page names a CDN (the offline plugin's shim is the repository's own copy)."""
    hosts = re.compile(r'(?:src|href)="https?://(?:unpkg\.com|cdn\.jsdelivr\.net|fonts\.googleapis\.com)')
    offending = [str(p.relative_to(site)) for p in site.rglob("*.html") if hosts.search(p.read_text())]
    assert offending == []
