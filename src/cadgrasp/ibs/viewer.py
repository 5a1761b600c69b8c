"""A grasp viewer people can read: one grasp at a time, the hand drawn as its geometry, layers that switch on and off.

``render_viewer`` writes one self-contained HTML file (no external scripts or fonts): a selector picks the grasp, and
check boxes switch the cloud, the IBS surface, the contacts and the hand. The hand is drawn as the triangles of its
cover (``kinematics.cover``: every collision geom grown to contain its part of the visual mesh, the geometry the
simulator's grasp-pose checks measure on), shaded, at the grasp's joints; the cloud is coloured per object where the
observation is segmented, else by height above the table. ``render_viewer_png`` draws the best grasp the same way
for a still picture: the cloud as splats, the hand's triangles over it, its IBS contacts on top.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw
from scipy.spatial import ConvexHull

from cadgrasp.ibs.viz import COLOURS, save_with_legend
from cadgrasp.kinematics import HandModel
from cadgrasp.kinematics.cover import cover_pieces
from cadgrasp.rendering.camera import CameraIntrinsics, look_at
from cadgrasp.structures import GraspSet

HAND_RGB = (120, 170, 230)
SEGMENT_PALETTE = (
    (231, 111, 81), (42, 157, 143), (233, 196, 106), (155, 93, 229), (244, 162, 97),
    (38, 70, 83), (0, 150, 199), (214, 40, 40), (106, 153, 78), (188, 108, 37),
)  # fmt: skip
"""Object colours by segment label (cycled); the table (label 0) stays grey."""


@dataclass
class GraspLayers:
    """What the viewer draws of one grasp, in the picture's frame [m]."""

    label: str
    hand_vertices: np.ndarray
    """(V, 3) the hand's cover vertices at the grasp."""
    hand_faces: np.ndarray
    """(F, 3) int triangles into ``hand_vertices``."""
    sets: dict[str, np.ndarray] = field(default_factory=dict)
    """IBS point sets by ``ibs.viz`` name: ``surface``, ``other``, ``thumb`` ((n, 3) each)."""


class HandMesher:
    """The triangles of a hand's cover at any grasp: each piece's convex hull (``kinematics.cover``), in its link's
    frame, moved by forward kinematics."""

    def __init__(self, hand: str) -> None:
        self.model = HandModel(hand)
        by_name = {lk.name: i for i, lk in enumerate(self.model.links)}
        verts, faces, links, n = [], [], [], 0
        for piece in cover_pieces(self.model.spec):
            if piece.body not in by_name:
                continue
            p = piece.points()
            hull = ConvexHull(p)
            used = np.unique(hull.simplices)
            remap = np.full(len(p), -1)
            remap[used] = np.arange(len(used)) + n
            verts.append(p[used])
            faces.append(remap[hull.simplices])
            links.append(np.full(len(used), by_name[piece.body]))
            n += len(used)
        self.vertices = torch.as_tensor(np.concatenate(verts), dtype=torch.float32)
        self.faces = np.concatenate(faces)
        self.link = torch.as_tensor(np.concatenate(links))

    def at(self, grasps: GraspSet, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3) vertices [m, table frame] and (F, 3) faces of grasp ``i``."""
        with torch.no_grad():
            poses = self.model.forward_kinematics(
                torch.as_tensor(grasps.q[i : i + 1], dtype=torch.float32),
                torch.as_tensor(grasps.T_table_wrist[i : i + 1], dtype=torch.float32),
            )[0]
            R, t = poses[self.link, :3, :3], poses[self.link, :3, 3]
            v = (R @ self.vertices[:, :, None]).squeeze(-1) + t
        return v.double().numpy(), self.faces


def cloud_colours(points: np.ndarray, labels: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) uint8 colours of a table-frame cloud (N, 3) [m]: per object by segment label (0: the table, grey),
    else by height above the table (grey at the top, through warm colours to 15 cm)."""
    n = len(points)
    if labels is not None and len(labels) == n:
        lab = np.asarray(labels).astype(int)
        pal = np.array(SEGMENT_PALETTE, np.uint8)
        out = pal[np.mod(lab - 1, len(pal))]
        out[lab <= 0] = (170, 170, 170)
        return out
    h = np.clip(np.asarray(points)[:, 2] / 0.15, 0.0, 1.0)[:, None]
    lo, hi = np.array([170, 170, 170]), np.array([214, 95, 40])
    return np.round(lo + (hi - lo) * np.sqrt(h)).astype(np.uint8)


# <body data-drawn="primitives drawn" data-error="first uncaught error" data-grasps="grasps">: read by the browser test
_HTML = """<!DOCTYPE html><html><head><meta charset="utf-8"><title>%(title)s</title>
<style>body{font-family:sans-serif;margin:0}#c{display:block}#l{position:absolute;top:8px;left:8px;
background:#fffd;padding:6px 8px;font-size:13px;line-height:1.6}</style></head><body>
<div id="l"><b>%(title)s</b><br>grasp <select id="g"></select><br>
<label><input type="checkbox" id="cloud" checked> cloud</label>
<label><input type="checkbox" id="surface" checked> IBS surface</label>
<label><input type="checkbox" id="contacts" checked> contacts</label>
<label><input type="checkbox" id="hand" checked> hand</label><br>
<span style="color:rgb(%(other)s)">&#9632;</span> other-finger contact
<span style="color:rgb(%(thumb)s)">&#9632;</span> thumb contact
<span style="color:rgb(%(surf)s)">&#9632;</span> IBS surface<br>drag: rotate, wheel: zoom</div>
<canvas id="c"></canvas>
<script>onerror=m=>{document.body.dataset.error=m}</script><script>
const D=%(data)s;const c=document.getElementById('c'),x=c.getContext('2d'),sel=document.getElementById('g');
D.grasps.forEach((g,i)=>{const o=document.createElement('option');o.value=i;o.textContent=g.label;sel.appendChild(o)});
document.body.dataset.grasps=D.grasps.length;
let yaw=0.8,pitch=0.55,zoom=2200;const on=id=>document.getElementById(id).checked;
function size(){c.width=innerWidth;c.height=innerHeight;draw()}
function draw(){x.fillStyle='#fff';x.fillRect(0,0,c.width,c.height);const cy=Math.cos(yaw),sy=Math.sin(yaw),
cp=Math.cos(pitch),sp=Math.sin(pitch);const pr=(a,b,z)=>{const X=cy*a-sy*b,Y=sy*a+cy*b;return[cp*Y-sp*z,X,sp*Y+cp*z]};
const W=c.width/2,H=c.height/2,P=[];const g=D.grasps[+sel.value||0];
if(on('cloud')){const p=D.scene.p,k=D.scene.c;for(let i=0;i<p.length;i+=3){const q=pr(p[i],p[i+1],p[i+2]);
P.push([q[0],0,W+q[1]*zoom,H-q[2]*zoom,'rgb('+k[i]+','+k[i+1]+','+k[i+2]+')',2])}}
const add=(p,col,r,bias)=>{for(let i=0;i<p.length;i+=3){const q=pr(p[i],p[i+1],p[i+2]);
P.push([q[0]+bias,0,W+q[1]*zoom,H-q[2]*zoom,col,r])}};
if(g&&on('surface'))add(g.surface,'rgb(%(surf)s)',3,0);
if(g&&on('contacts')){add(g.other,'rgb(%(other)s)',6,-0.004);add(g.thumb,'rgb(%(thumb)s)',6,-0.004)}
if(g&&on('hand')){const v=g.hv,f=g.hf,V=[];for(let i=0;i<v.length;i+=3)V.push(pr(v[i],v[i+1],v[i+2]));
for(let i=0;i<f.length;i+=3){const a=V[f[i]],b=V[f[i+1]],e=V[f[i+2]];
const ux=b[1]-a[1],uy=b[2]-a[2],uz=b[0]-a[0],wx=e[1]-a[1],wy=e[2]-a[2],wz=e[0]-a[0];
let nx=uy*wz-uz*wy,ny=uz*wx-ux*wz,nz=ux*wy-uy*wx;const L=Math.hypot(nx,ny,nz)||1;
const s=0.35+0.65*Math.abs((0.3*nx+0.8*ny-0.5*nz)/L);
P.push([(a[0]+b[0]+e[0])/3,1,[W+a[1]*zoom,H-a[2]*zoom,W+b[1]*zoom,H-b[2]*zoom,W+e[1]*zoom,H-e[2]*zoom],0,
'rgb('+(%(hand_r)s*s|0)+','+(%(hand_g)s*s|0)+','+(%(hand_b)s*s|0)+')',0])}}
P.sort((u,v)=>u[0]-v[0]);for(const q of P){if(q[1]===1){const t=q[2];x.fillStyle=q[4];x.strokeStyle=q[4];
x.beginPath();x.moveTo(t[0],t[1]);x.lineTo(t[2],t[3]);x.lineTo(t[4],t[5]);x.closePath();x.fill();x.stroke()}
else{x.fillStyle=q[4];x.fillRect(q[2]-q[5]/2,q[3]-q[5]/2,q[5],q[5])}}document.body.dataset.drawn=P.length}
let d=null;c.onmousedown=e=>d=[e.clientX,e.clientY];onmouseup=()=>d=null;onmousemove=e=>{if(!d)return;
yaw+=(e.clientX-d[0])*0.01;pitch+=(e.clientY-d[1])*0.01;d=[e.clientX,e.clientY];draw()};
c.onwheel=e=>{zoom*=e.deltaY<0?1.1:0.9;draw();e.preventDefault()};onresize=size;
for(const id of['g','cloud','surface','contacts','hand'])document.getElementById(id).onchange=draw;size();
</script></body></html>"""


def _flat(a: np.ndarray, digits: int = 4) -> list:
    return np.round(np.asarray(a, np.float64).reshape(-1), digits).tolist()


def render_viewer(
    scene: np.ndarray, colours: np.ndarray, grasps: list[GraspLayers], out: str | Path, title: str = "grasps"
) -> Path:
    """The self-contained viewer (module docstring) of a cloud (N, 3) [m] with colours (N, 3) uint8 and the grasps'
    layers (best first), all in one frame."""
    data = {
        "scene": {"p": _flat(scene), "c": np.asarray(colours, np.uint8).reshape(-1).tolist()},
        "grasps": [
            {
                "label": g.label,
                "hv": _flat(g.hand_vertices),
                "hf": np.asarray(g.hand_faces, np.int64).reshape(-1).tolist(),
                **{k: _flat(g.sets.get(k, np.zeros((0, 3)))) for k in ("surface", "other", "thumb")},
            }
            for g in grasps
        ],
    }
    rgb = lambda k: ",".join(str(v) for v in COLOURS[k])  # noqa: E731
    html = _HTML % {
        "title": title,
        "data": json.dumps(data, separators=(",", ":")),
        "other": rgb("other"),
        "thumb": rgb("thumb"),
        "surf": rgb("surface"),
        "hand_r": HAND_RGB[0],
        "hand_g": HAND_RGB[1],
        "hand_b": HAND_RGB[2],
    }
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(html)
    return out


def _raster(
    img: np.ndarray, zb: np.ndarray, uv: np.ndarray, z: np.ndarray, faces: np.ndarray, colours: np.ndarray
) -> None:
    """Fill triangles ``faces`` (F, 3) of vertices at pixels ``uv`` (V, 2) and depths ``z`` (V,) [m] into ``img``
    (H, W, 3) with ``colours`` (F, 3), where nearer than the depth buffer ``zb`` (H, W), which they update."""
    H, W = zb.shape
    for t, (a, b, c) in enumerate(faces):
        (x0, y0), (x1, y1), (x2, y2) = uv[a], uv[b], uv[c]
        lo_x, hi_x = int(max(np.floor(min(x0, x1, x2)), 0)), int(min(np.ceil(max(x0, x1, x2)), W - 1))
        lo_y, hi_y = int(max(np.floor(min(y0, y1, y2)), 0)), int(min(np.ceil(max(y0, y1, y2)), H - 1))
        if lo_x > hi_x or lo_y > hi_y:
            continue
        det = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
        if abs(det) < 1e-9:
            continue
        px, py = np.meshgrid(np.arange(lo_x, hi_x + 1) + 0.5, np.arange(lo_y, hi_y + 1) + 0.5)
        w0 = ((y1 - y2) * (px - x2) + (x2 - x1) * (py - y2)) / det
        w1 = ((y2 - y0) * (px - x2) + (x0 - x2) * (py - y2)) / det
        w2 = 1 - w0 - w1
        inside = (w0 >= -1e-6) & (w1 >= -1e-6) & (w2 >= -1e-6)
        depth = w0 * z[a] + w1 * z[b] + w2 * z[c]
        win = zb[lo_y : hi_y + 1, lo_x : hi_x + 1]
        near = inside & (depth < win)
        win[near] = depth[near]
        img[lo_y : hi_y + 1, lo_x : hi_x + 1][near] = colours[t].astype(np.uint8)


def render_viewer_png(
    scene: np.ndarray,
    colours: np.ndarray,
    grasp: GraspLayers | None,
    out: str | Path,
    size: tuple[int, int] = (640, 480),
    title: str = "",
) -> Path:
    """Two views (oblique and side) of the cloud with one grasp: its hand as shaded triangles over the cloud, its IBS
    surface and contacts on top, a legend."""
    intr = CameraIntrinsics().resized(*size)
    W, H = size
    canvas = Image.new("RGB", (2 * W, H + 40), "white")
    for k, eye in enumerate((np.array([0.28, -0.28, 0.3]), np.array([0.0, -0.4, 0.08]))):
        T = np.linalg.inv(look_at(eye, np.zeros(3)))

        def project(p: np.ndarray, T: np.ndarray = T) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            q = p @ T[:3, :3].T + T[:3, 3]
            z = np.maximum(q[:, 2], 1e-3)
            return intr.fx * q[:, 0] / z + intr.cx, intr.fy * q[:, 1] / z + intr.cy, q[:, 2]

        img = np.full((H, W, 3), 255, np.uint8)
        zb = np.full((H, W), np.inf)
        if grasp is not None:  # the hand first, into the depth buffer: the cloud in front of it still shows
            hu, hv, hz = project(grasp.hand_vertices)
            f = np.asarray(grasp.hand_faces)
            P = grasp.hand_vertices @ T[:3, :3].T + T[:3, 3]
            nrm = np.cross(P[f[:, 1]] - P[f[:, 0]], P[f[:, 2]] - P[f[:, 0]])
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
            shade = 0.35 + 0.65 * np.abs(nrm @ np.array([0.3, -0.5, -0.8]) / np.linalg.norm([0.3, -0.5, -0.8]))
            _raster(img, zb, np.c_[hu, hv], hz, f, np.outer(shade, HAND_RGB))
        u, v, z = project(scene)
        for du in (0, 1):
            for dv in (0, 1):
                uu, vv = np.round(u).astype(int) + du, np.round(v).astype(int) + dv
                ok = (z > 0.01) & (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
                uu, vv, zz, cc = uu[ok], vv[ok], z[ok], np.asarray(colours)[ok]
                order = np.argsort(-zz)  # far first: near points cover them
                uu, vv, zz, cc = uu[order], vv[order], zz[order], cc[order]
                front = zz < zb[vv, uu] + 0.002
                img[vv[front], uu[front]] = cc[front]
        panel = Image.fromarray(img)
        draw = ImageDraw.Draw(panel)
        if grasp is not None:
            for name, r in (("surface", 0), ("other", 1), ("thumb", 1)):
                cu, cv, _ = project(grasp.sets.get(name, np.zeros((0, 3))))
                for a, b in zip(cu, cv):
                    if r:
                        draw.ellipse((a - r, b - r, a + r, b + r), fill=COLOURS[name])
                    else:
                        draw.point((a, b), fill=COLOURS[name])
        canvas.paste(panel, (k * W, 40))
    entries = [(HAND_RGB, "hand"), (COLOURS["surface"], "IBS surface"), (COLOURS["other"], "other-finger contact"),
               (COLOURS["thumb"], "thumb contact")]  # fmt: skip
    return save_with_legend(canvas, entries, title, out, gap=24)
