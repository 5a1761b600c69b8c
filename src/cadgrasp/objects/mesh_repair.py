"""Closing small holes in open meshes (scans and downloads are often open) before they are decomposed.

A hole is a loop of boundary edges (edges of one face only, after welding seams). A loop whose extent is small
against the object's (:data:`SMALL_HOLE_FRACTION` of its longest side) is a gap in a surface that should be closed:
it is filled by a fan of triangles from the loop's centroid, oriented against the loop's own faces. A large loop is an
opening of the shape itself (a bowl's rim, a mug modelled as one sheet) and is left alone: filling it would turn a
bowl into a solid with a lid. Meshes whose boundary is not a set of simple loops (a boundary vertex on two loops,
non-manifold edges) are not touched here; the caller remeshes them.
"""

from dataclasses import dataclass

import numpy as np

from cadgrasp.formats.meshes import weld

SMALL_HOLE_FRACTION = 0.25
"""A boundary loop whose bounding box's diagonal is under this fraction of the mesh's longest side is a hole."""


@dataclass(frozen=True)
class HoleFill:
    V: np.ndarray
    """(n, 3) vertices: the welded mesh's, then one centroid per filled hole."""
    F: np.ndarray
    """(m, 3) triangles: the mesh's, then the fans."""
    filled: int
    """Holes filled."""
    left_open: int
    """Boundary loops left open (openings of the shape, or a boundary that is no set of simple loops)."""
    simple: bool
    """Whether the boundary was a set of simple loops (False: nothing was filled)."""


def boundary_loops(F: np.ndarray) -> list[list[int]] | None:
    """The boundary loops of a welded triangle mesh as vertex cycles, each in the direction its faces run along it;
    None when the boundary is not a set of simple loops (an edge of more than two faces, two faces running one
    edge the same way, or a vertex where two loops meet)."""
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    und = np.sort(directed, axis=1)
    _, inv, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    if (counts > 2).any():
        return None
    boundary = directed[counts[inv.ravel()] == 1]
    nxt: dict[int, int] = {}
    for a, b in boundary:
        if int(a) in nxt:
            return None
        nxt[int(a)] = int(b)
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            if v not in nxt:
                return None
            v = nxt[v]
        if v != start:
            return None
        loops.append(loop)
    return loops


def fill_small_holes(V: np.ndarray, F: np.ndarray, fraction: float = SMALL_HOLE_FRACTION) -> HoleFill:
    """The mesh (vertices (n, 3), triangles (m, 3)) with its small holes filled (see the module docstring)."""
    V, F = weld(np.asarray(V, float), np.asarray(F, np.int64))
    loops = boundary_loops(F)
    if loops is None:
        return HoleFill(V, F, 0, 0, False)
    longest = float(np.ptp(V, axis=0).max())
    new_v, new_f, filled = [V], [F], 0
    n = len(V)
    for loop in loops:
        P = V[loop]
        if np.linalg.norm(np.ptp(P, axis=0)) >= fraction * longest:
            continue
        c = n
        n += 1
        new_v.append(P.mean(0, keepdims=True))
        # the loop runs a -> b along its faces; the fan runs b -> a so that every edge has two opposite faces
        new_f.append(np.array([[loop[(i + 1) % len(loop)], loop[i], c] for i in range(len(loop))], np.int64))
        filled += 1
    return HoleFill(np.concatenate(new_v), np.concatenate(new_f), filled, len(loops) - filled, True)
