"""The documentation site builds with every warning an error (``make docs``: ``mkdocs build --strict``).

A broken relative link or anchor, a page missing from the navigation, a
docstring the numpydoc parser cannot read: each fails this test.  Skipped
when the ``docs`` extra is not installed.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    any(importlib.util.find_spec(m) is None for m in ("mkdocs", "material", "mkdocstrings_handlers")),
    reason="needs the docs extra: pip install 'dereps[docs]'",
)


def _nav_pages(nav: list) -> list[str]:
    pages: list[str] = []
    for entry in nav:
        for value in entry.values():
            pages += _nav_pages(value) if isinstance(value, list) else [value]
    return pages


def test_every_top_level_page_is_in_the_navigation() -> None:
    import yaml

    nav = _nav_pages(yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"])
    pages = sorted(p.name for p in (ROOT / "docs").glob("*.md"))
    assert sorted(nav) == pages


def test_the_site_builds_strictly_with_the_api_reference(tmp_path: Path) -> None:
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
         "--site-dir", str(site)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert "WARNING" not in r.stderr, r.stderr[-4000:]
    for page in ("usage", "frames", "results", "space", "reliability", "development", "reference"):
        assert (site / page / "index.html").is_file(), page
    reference = (site / "reference" / "index.html").read_text()
    for name in ("dereps.promp.ProMP", "dereps.learn.learn", "dereps.learn.LearnConfig",
                 "dereps.tasks.spec.TaskSpec", "dereps.export.export_run", "dereps.tracking"):
        assert f'id="{name}"' in reference, name
