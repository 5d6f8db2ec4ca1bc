"""Redraw the images of docs/gallery.md: each shipped scenario is run in full and one figure or
one animation frame of it is written here, as a 256-colour PNG (each at most 150 kB).

    .venv/bin/python docs/figures/gallery/make_gallery.py              # every image (a few minutes)
    .venv/bin/python docs/figures/gallery/make_gallery.py swap-8 ...   # only these scenarios

A frame is drawn by :func:`cortege.animation.still`, the same drawing ``cortege animate`` makes
(the frame at time ``t`` of the animation at the default fps and speed); a figure is
``result.plot(name)``, the PNG ``cortege run`` writes as ``name.png``.
"""

from __future__ import annotations

import io
import sys
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: the largest image the gallery keeps in the repository
MAX_BYTES = 150_000


@dataclass(frozen=True)
class Entry:
    """One image: ``file`` in this folder, from a run of the shipped ``scenario``; ``still`` holds
    the keywords of :func:`cortege.animation.still` (a frame), ``figure`` the name of a run figure."""

    file: str
    scenario: str
    still: dict | None = None
    figure: str | None = None


ENTRIES = (
    Entry("v-figure-eight.png", "v-figure-eight", still={"t": 47.0}),
    Entry("example-2.2-noise.png", "example-2.2", figure="noise_monte_carlo"),
    Entry("example-4.1-delay.png", "example-4.1", figure="error_envelope"),
    Entry("example-4.2-switching.png", "example-4.2", figure="relative_x"),
    Entry("column-50-amplification.png", "column-50", figure="amplification"),
    Entry("column-headway-50-errors.png", "column-headway-50", figure="error_bounds"),
    Entry("swap-8.png", "swap-8", still={"t": 10.0}),
    Entry("wedge-obstacles.png", "wedge-obstacles", still={"t": 27.0, "follow": True, "window": 14.0}),
)


def _palette_png(fig, path: Path, dpi: int = 96) -> None:
    """A matplotlib figure as a 256-colour PNG (maximum coverage, no dithering: line art stays crisp)."""
    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    buf.seek(0)
    with Image.open(buf) as im:
        im.convert("RGB").quantize(256, method=Image.Quantize.MAXCOVERAGE, dither=Image.Dither.NONE).save(
            path, format="PNG", optimize=True)


def make(entries=ENTRIES) -> list[Path]:
    """Run each entry's scenario once and write its image; returns the paths written."""
    import cortege
    from cortege.animation import still

    results, written = {}, []
    for e in entries:
        t0 = time.perf_counter()
        if e.scenario not in results:
            results[e.scenario] = cortege.run(e.scenario)
        result, path = results[e.scenario], HERE / e.file
        if e.still is not None:
            still(result, path, **e.still)
        else:
            _palette_png(result.plot(e.figure), path)
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise SystemExit(f"{path.name} is {size / 1e3:.0f} kB, above the gallery's {MAX_BYTES / 1e3:.0f} kB")
        print(f"{path.name}: {size / 1e3:.0f} kB ({time.perf_counter() - t0:.1f} s)")
        written.append(path)
    return written


if __name__ == "__main__":
    only = set(sys.argv[1:])
    unknown = only - {e.scenario for e in ENTRIES}
    if unknown:
        raise SystemExit(f"no gallery entry for {', '.join(sorted(unknown))}; "
                         f"choose from {', '.join(sorted({e.scenario for e in ENTRIES}))}")
    make([e for e in ENTRIES if not only or e.scenario in only])
