"""Pictures of an IBS with the scene cloud and the hand: PNG (splats) and self-contained interactive HTML."""

import json
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

from cadgrasp.ibs.encoding import ibs_point_sets
from cadgrasp.ibs.frame import table_to_ibs
from cadgrasp.kinematics import HandModel, sample_hand_point_sets, transform_link_points
from cadgrasp.rendering.camera import CameraIntrinsics, look_at
from cadgrasp.structures import GraspSet, SparseIBS

COLOURS = {
    "scene": (150, 150, 150),
    "hand": (120, 170, 230),
    "surface": (240, 200, 60),
    "other": (220, 50, 50),
    "thumb": (40, 170, 60),
}
LABELS = {
    "scene": "scene cloud",
    "hand": "hand",
    "surface": "IBS surface",
    "other": "other-finger contact",
    "thumb": "thumb contact",
}


def layers(
    ibs: SparseIBS,
    scene_points_table: np.ndarray,
    grasps: GraspSet | None = None,
    grasp: int = 0,
    max_scene: int = 20000,
) -> dict[str, np.ndarray]:
    """Point layers in the IBS frame: the scene (within the cube, +-2 cm), the hand, the IBS sets."""
    half = ibs.extent_m / 2 + 0.02
    sc = table_to_ibs(np.asarray(scene_points_table, float), ibs.T_table_ibs)
    sc = sc[np.all(np.abs(sc) < half, axis=1)]
    if len(sc) > max_scene:
        sc = sc[np.random.default_rng(0).choice(len(sc), max_scene, replace=False)]
    out = {"scene": sc}
    if grasps is not None:
        hm = HandModel(grasps.hand)
        ps = sample_hand_point_sets(hm)
        with torch.no_grad():
            poses = hm.forward_kinematics(
                torch.as_tensor(grasps.q[grasp : grasp + 1], dtype=torch.float32),
                torch.as_tensor(grasps.T_table_wrist[grasp : grasp + 1], dtype=torch.float32),
            )
            h = transform_link_points(poses, ps.surface_points, ps.surface_link)[0].double().numpy()
        out["hand"] = table_to_ibs(h, ibs.T_table_ibs)
    out.update(ibs_point_sets(ibs))
    return out


def render_png(
    lay: dict[str, np.ndarray], out: str | Path, size: tuple[int, int] = (640, 480), title: str = ""
) -> Path:
    """Two views (oblique and side) of the layers, z-buffered splats, with a legend."""
    intr = CameraIntrinsics().resized(*size)
    panels = []
    for eye in (np.array([0.28, -0.28, 0.3]), np.array([0.0, -0.4, 0.08])):
        T = np.linalg.inv(look_at(eye, np.zeros(3)))
        img = np.full((intr.height, intr.width, 3), 255, dtype=np.uint8)
        zb = np.full((intr.height, intr.width), np.inf)
        for name in ("scene", "hand", "surface", "other", "thumb"):
            if name not in lay or not len(lay[name]):
                continue
            p = lay[name] @ T[:3, :3].T + T[:3, 3]
            p = p[p[:, 2] > 0.01]
            u = np.round(intr.fx * p[:, 0] / p[:, 2] + intr.cx).astype(int)
            v = np.round(intr.fy * p[:, 1] / p[:, 2] + intr.cy).astype(int)
            r = 3 if name in ("other", "thumb") else (2 if name == "surface" else 1)
            bias = -0.01 if name in ("other", "thumb") else 0.0  # contacts drawn on top of the surface
            for du in range(-r + 1, r):
                for dv in range(-r + 1, r):
                    uu, vv = u + du, v + dv
                    ok = (uu >= 0) & (uu < intr.width) & (vv >= 0) & (vv < intr.height)
                    uu, vv, z = uu[ok], vv[ok], p[ok, 2] + bias
                    front = z < zb[vv, uu]
                    img[vv[front], uu[front]] = COLOURS[name]
                    zb[vv[front], uu[front]] = z[front]
        panels.append(img)
    W, H = size
    canvas = Image.new("RGB", (2 * W, H + 40), "white")
    for i, p in enumerate(panels):
        canvas.paste(Image.fromarray(p), (i * W, 40))
    entries = [(COLOURS[n], f"{LABELS[n]} ({len(lay[n])})") for n in ("scene", "hand", "surface", "other", "thumb")
               if n in lay]  # fmt: skip
    return save_with_legend(canvas, entries, title, out, gap=20)


def save_with_legend(canvas: Image.Image, entries: list[tuple[tuple, str]], title: str, out: str | Path, gap: int):
    """Write ``canvas`` to ``out`` with ``title`` and a legend row (a colour swatch and its label per entry, ``gap`` +
    7 px per character apart) across its top 40 px; returns the path."""
    draw = ImageDraw.Draw(canvas)
    x = 6
    for colour, label in entries:
        draw.rectangle([x, 24, x + 10, 34], fill=colour)
        draw.text((x + 14, 23), label, fill=(0, 0, 0))
        x += gap + 7 * len(label)
    draw.text((6, 4), title, fill=(0, 0, 0))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(out)
    return out


# <body data-drawn="points drawn" data-error="first uncaught error">: read by the browser test (tests/test_html_view.py)
_HTML = """<!DOCTYPE html><html><head><meta charset="utf-8"><title>%(title)s</title>
<style>body{font-family:sans-serif;margin:0}#c{display:block}#l{position:absolute;top:8px;left:8px;
background:#fffc;padding:6px;font-size:13px}</style></head><body><div id="l"><b>%(title)s</b><br>drag: rotate,
wheel: zoom<br>%(legend)s</div><canvas id="c"></canvas>
<script>onerror=m=>{document.body.dataset.error=m}</script><script>
const L=%(data)s;const c=document.getElementById('c'),x=c.getContext('2d');let yaw=0.8,pitch=0.5,zoom=2200;
function size(){c.width=innerWidth;c.height=innerHeight;draw()}
function draw(){x.fillStyle='#fff';x.fillRect(0,0,c.width,c.height);const cy=Math.cos(yaw),sy=Math.sin(yaw),
cp=Math.cos(pitch),sp=Math.sin(pitch);const P=[];for(const l of L){for(let i=0;i<l.p.length;i+=3){
const a=l.p[i],b=l.p[i+1],z=l.p[i+2];const X=cy*a-sy*b,Y=sy*a+cy*b;const Yp=cp*Y-sp*z,Z=sp*Y+cp*z;
P.push([Yp,X,Z,l.c,l.r])}}P.sort((u,v)=>u[0]-v[0]);for(const q of P){x.fillStyle=q[3];
x.fillRect(c.width/2+q[1]*zoom-q[4]/2,c.height/2-q[2]*zoom-q[4]/2,q[4],q[4])}document.body.dataset.drawn=P.length}
let d=null;c.onmousedown=e=>d=[e.clientX,e.clientY];onmouseup=()=>d=null;onmousemove=e=>{if(!d)return;
yaw+=(e.clientX-d[0])*0.01;pitch+=(e.clientY-d[1])*0.01;d=[e.clientX,e.clientY];draw()};
c.onwheel=e=>{zoom*=e.deltaY<0?1.1:0.9;draw();e.preventDefault()};onresize=size;size();
</script></body></html>"""


def render_html(lay: dict[str, np.ndarray], out: str | Path, title: str = "IBS") -> Path:
    """A self-contained HTML file (no external scripts) with a rotatable point view of the layers."""
    data, legend = [], []
    for name in ("scene", "hand", "surface", "other", "thumb"):
        if name in lay and len(lay[name]):
            rgb = "rgb({},{},{})".format(*COLOURS[name])
            r = 5 if name in ("other", "thumb") else (3 if name == "surface" else 2)
            data.append({"p": np.round(lay[name], 4).ravel().tolist(), "c": rgb, "r": r})
            legend.append(f'<span style="color:{rgb}">&#9632;</span> {LABELS[name]} ({len(lay[name])})')
    html = _HTML % {"title": title, "legend": "<br>".join(legend), "data": json.dumps(data)}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(html)
    return out
