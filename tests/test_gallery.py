"""docs/gallery.md: every scenario it names is shipped and loads, every image it shows exists, is a
PNG of at most 150 kB, and is one that docs/figures/gallery/make_gallery.py redraws."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest
from PIL import Image

from cortege.scenario import load_scenario, shipped_scenarios

ROOT = Path(__file__).resolve().parents[1]
GALLERY = ROOT / "docs" / "gallery.md"
TEXT = GALLERY.read_text(encoding="utf-8")
IMAGES = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", TEXT)
#: scenario names in the commands the gallery shows (cortege run NAME …, cortege validate NAME)
NAMED = sorted(set(re.findall(r"cortege (?:run|validate) ([a-z0-9][a-z0-9.\-]*)", TEXT)))


def _script():
    spec = importlib.util.spec_from_file_location("make_gallery", ROOT / "docs" / "figures" / "gallery" / "make_gallery.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    try:
        spec.loader.exec_module(module)  # defines ENTRIES; runs nothing
    finally:
        del sys.modules[spec.name]
    return module


def test_the_gallery_shows_images_and_names_scenarios():
    assert len(IMAGES) >= 7 and len(NAMED) >= 7, (IMAGES, NAMED)


@pytest.mark.parametrize("name", NAMED)
def test_every_scenario_the_gallery_names_is_shipped_and_loads(name):
    assert name in shipped_scenarios()
    assert load_scenario(name).name == name


@pytest.mark.parametrize("link", IMAGES)
def test_every_image_the_gallery_links_exists_and_is_a_small_png(link):
    path = (GALLERY.parent / link).resolve()
    assert path.is_file(), f"{link} is missing: run docs/figures/gallery/make_gallery.py"
    assert path.stat().st_size <= 150_000, f"{link}: {path.stat().st_size} bytes"
    with Image.open(path) as im:
        assert im.format == "PNG" and min(im.size) >= 200


def test_the_script_redraws_exactly_the_images_the_gallery_shows():
    script = _script()
    drawn = {f"figures/gallery/{e.file}" for e in script.ENTRIES}
    assert drawn == set(IMAGES)
    assert {e.scenario for e in script.ENTRIES} <= set(NAMED)  # each image's scenario has its command
    for e in script.ENTRIES:
        assert (e.still is None) != (e.figure is None), e
        assert e.scenario in TEXT
