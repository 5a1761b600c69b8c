"""The self-contained HTML view (cadgrasp.ibs.viz.render_html): offline, and drawn by a real browser.

The browser half runs Debian's headless Chromium when /usr/bin/chromium exists (``apt-get install -y chromium``)
and is skipped otherwise. The page reports on its ``<body>``: ``data-drawn`` (points drawn) and ``data-error``
(the first uncaught error), which ``--dump-dom`` shows; console messages come from ``--enable-logging=stderr``.
"""

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cadgrasp.ibs.viz import COLOURS, render_html

CHROMIUM = Path("/usr/bin/chromium")
SIZE = (800, 600)
LEGEND_BOX = (300, 130)
"""(width, height) [px] of the top-left corner the legend may cover; the canvas check looks elsewhere."""


def _layers() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {
        "scene": rng.uniform(-0.1, 0.1, (400, 3)),
        "hand": rng.normal(0, 0.02, (150, 3)) + [0, 0, 0.05],
        "surface": rng.uniform(-0.04, 0.04, (120, 3)),
        "other": rng.uniform(-0.02, 0.02, (15, 3)),
        "thumb": rng.uniform(-0.02, 0.02, (10, 3)) + [0.03, 0, 0],
    }


def _chromium(tmp: Path, url: str, *mode: str) -> subprocess.CompletedProcess:
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp / 'profile'}",
        "--host-resolver-rules=MAP * ~NOTFOUND",  # nothing outside the file can load
        f"--window-size={SIZE[0]},{SIZE[1]}",
        "--enable-logging=stderr",
        "--v=0",
    ]
    env = {"HOME": str(tmp), "PATH": "/usr/bin:/bin", "LANG": "C.UTF-8"}
    return subprocess.run(
        [str(CHROMIUM), *flags, *mode, url], capture_output=True, text=True, timeout=60, env=env, cwd=tmp
    )


def _console(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ":CONSOLE" in ln or "Uncaught" in ln]


def _body_attrs(dom: str) -> dict[str, str]:
    m = re.search(r"<body([^>]*)>", dom)
    assert m, f"no <body> in the dumped DOM: {dom[:300]!r}"
    return dict(re.findall(r'data-([a-z]+)="([^"]*)"', m.group(1)))


def test_html_is_self_contained(tmp_path):
    lay = _layers()
    html = render_html(lay, tmp_path / "v.html", title="unit").read_text()
    assert not re.search(r"https?://", html), "the view must work offline: no http(s) references"
    assert not re.search(r"<(script|link|img|iframe)\b[^>]*\b(src|href)\s*=", html), "no external resources"
    assert "@import" not in html
    for name in lay:
        assert "rgb({},{},{})".format(*COLOURS[name]) in html


@pytest.mark.skipif(not CHROMIUM.exists(), reason="headless Chromium not installed (apt-get install -y chromium)")
def test_html_view_draws_in_headless_chromium(tmp_path):
    lay = _layers()
    page = render_html(lay, tmp_path / "v.html", title="browser test")
    shot = tmp_path / "shot.png"
    run = _chromium(tmp_path, page.resolve().as_uri(), "--dump-dom", f"--screenshot={shot}")  # one browser start
    assert run.returncode == 0 and shot.is_file(), run.stderr[-2000:]
    attrs = _body_attrs(run.stdout)
    assert "error" not in attrs, f"uncaught error in the page: {attrs['error']}"
    assert attrs.get("drawn") == str(sum(len(v) for v in lay.values())), attrs
    assert _console(run.stderr) == [], _console(run.stderr)
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[:2] == (SIZE[1], SIZE[0])
    canvas = img.copy()
    canvas[: LEGEND_BOX[1], : LEGEND_BOX[0]] = 255  # the legend is HTML, not canvas
    assert canvas.reshape(-1, 3).std(0).max() > 5.0, "the canvas is blank"
    for name in ("scene", "surface", "thumb"):  # each layer's colour is on the canvas
        hit = np.all(np.abs(canvas - COLOURS[name]) <= 12, axis=2).sum()
        assert hit >= 20, f"{name} layer not drawn ({hit} px of its colour)"


@pytest.mark.skipif(not CHROMIUM.exists(), reason="headless Chromium not installed (apt-get install -y chromium)")
def test_browser_check_sees_a_broken_page(tmp_path):
    """The checks above can fail: a page whose data is broken reports the error and draws nothing."""
    page = render_html(_layers(), tmp_path / "v.html")
    html = page.read_text()
    page.write_text(html.replace("const L=", "const L=notDefinedAnywhere||", 1))
    run = _chromium(tmp_path, page.resolve().as_uri(), "--dump-dom")
    attrs = _body_attrs(run.stdout)
    assert "notDefinedAnywhere" in attrs.get("error", "") and "drawn" not in attrs
    assert any("notDefinedAnywhere" in ln for ln in _console(run.stderr))


def _viewer_page(tmp_path):
    from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
    from cadgrasp.formats import load_grasps, load_scene
    from cadgrasp.ibs.scene_points import ScenePoints
    from cadgrasp.ibs.viewer import GraspLayers, HandMesher, cloud_colours, render_viewer

    scene = load_scene(BOX_SCENE)
    g = load_grasps(BOX_GRASPS["leap"])
    centre = np.r_[g.T_table_wrist[0, :2, 3], 0.0]
    cloud = ScenePoints(scene).scene_set(centre[:2])
    mesher = HandMesher("leap")
    grasps = []
    for i, shift in enumerate((0.0, 0.05)):  # the stored grasp and a copy moved 5 cm: two grasps to choose from
        v, f = mesher.at(g, 0)
        contacts = {"thumb": v[:20] - centre, "other": v[-20:] - centre, "surface": v[::7] - centre}
        grasps.append(GraspLayers(f"#{i + 1}", v - centre + [shift, 0, 0], f, contacts))
    pts = cloud - centre
    return render_viewer(pts, cloud_colours(cloud), grasps, tmp_path / "viewer.html", title="viewer test"), grasps


def test_viewer_is_self_contained_with_one_grasp_at_a_time(tmp_path):
    page, grasps = _viewer_page(tmp_path)
    html = page.read_text()
    assert not re.search(r"https?://", html) and not re.search(r"<(script|link|img)\b[^>]*\b(src|href)\s*=", html)
    for layer in ("cloud", "surface", "contacts", "hand"):  # the layer switches
        assert f'id="{layer}"' in html
    assert '<select id="g">' in html and len(grasps[0].hand_faces) > 500  # the hand as triangles, not points


@pytest.mark.skipif(not CHROMIUM.exists(), reason="headless Chromium not installed (apt-get install -y chromium)")
def test_viewer_draws_the_hand_in_headless_chromium(tmp_path):
    from cadgrasp.ibs.viewer import HAND_RGB

    page, grasps = _viewer_page(tmp_path)
    shot = tmp_path / "shot.png"
    run = _chromium(tmp_path, page.resolve().as_uri(), "--dump-dom", f"--screenshot={shot}")
    assert run.returncode == 0 and shot.is_file(), run.stderr[-2000:]
    attrs = _body_attrs(run.stdout)
    assert "error" not in attrs, f"uncaught error in the page: {attrs['error']}"
    assert attrs.get("grasps") == "2" and int(attrs.get("drawn", 0)) > len(grasps[0].hand_faces)
    assert _console(run.stderr) == [], _console(run.stderr)
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    canvas = img.copy()
    canvas[:160, :420] = 255  # the legend and controls are HTML
    # the hand is visible: many pixels of its shaded blue (its hue at any shade: b > g > r, saturated)
    r, g, b = canvas[..., 0], canvas[..., 1], canvas[..., 2]
    blue = (b > g) & (g > r) & (b - r > 40) & (np.abs(b * HAND_RGB[0] - r * HAND_RGB[2]) < 40 * b)
    assert blue.sum() > 2000, f"the hand is not visible ({blue.sum()} px)"
