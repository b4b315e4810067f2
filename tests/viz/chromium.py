"""Headless Chromium for the viewer's tests: Debian's ``chromium`` driven by Playwright.

Playwright's Python package talks to the browser over its DevTools protocol; it is given the
system browser (``executable_path``), so nothing is downloaded. WebGL (plotly's 3D) runs on
SwiftShader, Chromium's software renderer, so the tests need no GPU. Every wait has a timeout:
a hung page fails the test instead of blocking CI.

Also what made ``docs/images/queryocc-viz.png``::

    .venv/bin/python tests/viz/chromium.py scene.html docs/images/queryocc-viz.png
"""

from __future__ import annotations

import contextlib
import io
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Final

import numpy as np
from PIL import Image

#: Debian's package installs the launcher here (``.ci/run`` installs it when missing)
CHROMIUM: Final[str] = "/usr/bin/chromium"
LAUNCH_TIMEOUT_MS: Final[int] = 60_000
#: one keyframe of a full Occ3D scene takes a few seconds on SwiftShader with 2 cores
RENDER_TIMEOUT_MS: Final[int] = 120_000
CHROMIUM_ARGS: Final[tuple[str, ...]] = (
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--no-sandbox",  # CI runs as root
)


def chromium_path() -> str:
    """The system Chromium, or FileNotFoundError (the `needs_chromium` fixture of conftest.py
    turns it into a skip, or under --require-browser a failure)."""
    path = shutil.which("chromium") or (CHROMIUM if Path(CHROMIUM).exists() else None)
    if path is None:
        raise FileNotFoundError(
            f"{CHROMIUM} not found: install Debian's chromium (apt-get install -y chromium; "
            ".ci/run does it) to run the viewer's browser tests"
        )
    return path


@contextlib.contextmanager
def browser_page(width_px: int = 1000, height_px: int = 560) -> Iterator[Any]:
    """A Chromium page of the given viewport that refuses every non-``file:`` request (and
    records it in ``page.network_requests``)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=chromium_path(),
            args=list(CHROMIUM_ARGS),
            timeout=LAUNCH_TIMEOUT_MS,
        )
        try:
            page = browser.new_page(viewport={"width": width_px, "height": height_px})
            page.set_default_timeout(RENDER_TIMEOUT_MS)
            page.network_requests = []  # type: ignore[attr-defined]
            page.page_errors = []  # type: ignore[attr-defined]

            def refuse(route: Any) -> None:
                page.network_requests.append(route.request.url)  # type: ignore[attr-defined]
                route.abort()

            page.route("http://**/*", refuse)
            page.route("https://**/*", refuse)
            page.on("pageerror", lambda error: page.page_errors.append(str(error)))  # type: ignore[attr-defined]
            yield page
        finally:
            browser.close()


def open_viewer(page: Any, html: Path) -> None:
    """Load the page and wait until its first keyframe is drawn."""
    page.goto(html.resolve().as_uri())
    wait_for_keyframe(page, 0)


def wait_for_keyframe(page: Any, k: int) -> None:
    page.wait_for_selector(f"#queryocc-plot[data-rendered='{k}']", timeout=RENDER_TIMEOUT_MS)


def screenshot(page: Any, path: Path | None = None) -> np.ndarray:
    """``(h, w, 3)`` uint8 RGB of the viewport (also written to ``path`` when given)."""
    png = page.screenshot(path=str(path) if path is not None else None)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def palette_classes_seen(
    picture: np.ndarray, palette: np.ndarray, min_pixels: int = 150
) -> dict[int, int]:
    """Palette entries whose colour covers at least ``min_pixels`` pixels, shading allowed.

    The page lights its cubes, so a face shows its class colour scaled by a shade: a pixel counts
    for the palette colour of the same hue direction (RGB cosine > 0.995) at 0.35 to 1.6 times
    its brightness. Unsaturated colours (black, greys, white: the background's too) are not
    counted, and colours of one hue (driveable surface and sidewalk) count as one.
    """
    pixels = picture.reshape(-1, 3).astype(np.float64)
    colours = palette.astype(np.float64)
    saturated = (colours.max(axis=1) - colours.min(axis=1)) > 60
    pixel_saturated = (pixels.max(axis=1) - pixels.min(axis=1)) > 40
    pixels = pixels[pixel_saturated]
    norm_p = np.linalg.norm(pixels, axis=1, keepdims=True)
    norm_c = np.linalg.norm(colours, axis=1, keepdims=True)
    cosine = (pixels / np.maximum(norm_p, 1e-9)) @ (colours / np.maximum(norm_c, 1e-9)).T
    ratio = norm_p / np.maximum(norm_c.T, 1e-9)
    match = (cosine > 0.995) & (ratio > 0.35) & (ratio < 1.6) & saturated[None, :]
    best = np.where(match.any(axis=1), np.argmax(np.where(match, cosine, -1.0), axis=1), -1)
    counts = np.bincount(best[best >= 0], minlength=len(colours))
    seen: dict[int, int] = {}
    hues: set[tuple[int, ...]] = set()
    for c in np.argsort(-counts):
        hue = tuple(np.round(colours[c] / max(norm_c[c, 0], 1e-9), 2).tolist())
        if counts[c] >= min_pixels and hue not in hues:
            seen[int(c)] = int(counts[c])
            hues.add(hue)
    return seen


def main(argv: list[str]) -> int:
    """``chromium.py PAGE.html OUT.png [WIDTH HEIGHT]``: a screenshot of the first keyframe."""
    width, height = (int(argv[2]), int(argv[3])) if len(argv) == 4 else (1400, 640)
    with browser_page(width, height) as page:
        open_viewer(page, Path(argv[0]))
        screenshot(page, Path(argv[1]))
    print(f"wrote {argv[1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))


def rotation_frame_ms(page: Any, steps: int = 10) -> float:
    """Mean time of one redraw while the camera turns around the scene, milliseconds: what
    dragging the view costs (``Plotly.relayout`` of the first panel's camera, then two animation
    frames, so that the WebGL draw has been painted)."""
    return float(
        page.evaluate(
            """async (steps) => {
                const gd = document.getElementById('queryocc-plot');
                const t0 = performance.now();
                for (let s = 1; s <= steps; s++) {
                    const a = 2 * Math.PI * s / steps;
                    await Plotly.relayout(gd, {'scene.camera.eye':
                        {x: 1.1 * Math.cos(a), y: 1.1 * Math.sin(a), z: 0.65}});
                    await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
                }
                return (performance.now() - t0) / steps;
            }""",
            steps,
        )
    )
