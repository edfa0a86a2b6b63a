"""The page's files: everything index.html and the scripts load is in the package, and ships in the wheel."""

from __future__ import annotations

import fnmatch
import re
import tomllib
from pathlib import Path

from api.routers import ui

ROOT = Path(__file__).resolve().parents[3]
UI = ROOT / "api" / "ui"


def _package_globs() -> list[str]:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return list(data["tool"]["setuptools"]["package-data"]["*"])


def test_every_referenced_file_is_served_and_packaged() -> None:
    html = (UI / "index.html").read_text(encoding="utf-8")
    wanted = set(re.findall(r'(?:src|href)="/ui/([^"]+)"', html))
    for js in UI.glob("*.js"):
        wanted |= set(re.findall(r'from "\./([^"]+)"', js.read_text(encoding="utf-8")))
    assert {"app.js", "app.css", "api.js", "stream.js"} <= wanted
    globs = _package_globs()
    for name in sorted(wanted):
        assert (UI / name).is_file(), f"{name} is referenced but missing"
        assert name in ui.ASSETS, f"{name} is not served"
        assert any(fnmatch.fnmatch(name, g) for g in globs), f"{name} would not ship in the wheel ({globs})"
    assert (UI / "__init__.py").is_file()  # a package, so package-data applies to it


def test_nothing_is_loaded_from_another_host() -> None:
    for f in UI.iterdir():
        if f.suffix in {".html", ".js", ".css"}:
            text = f.read_text(encoding="utf-8")
            # the SVG namespace is an identifier, not a request
            urls = [u for u in re.findall(r"https?://[^\s\"'`)]+", text) if u != "http://www.w3.org/2000/svg"]
            assert not urls, f"{f.name} names {urls}"
