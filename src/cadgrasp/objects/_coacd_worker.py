"""CoACD run in a child process (it is native code that can crash on broken meshes, and must be stoppable
when it exceeds its time budget). Imports nothing heavy so that the child starts quickly."""

import numpy as np


def run(conn, V: np.ndarray, F: np.ndarray, threshold: float, max_parts: int, seed: int) -> None:
    """Send the convex parts ``[(V_k (n, 3) float64, F_k (m, 3) int64), ...]`` or an error text through ``conn``."""
    try:
        import coacd

        coacd.set_log_level("error")
        mesh = coacd.Mesh(np.asarray(V, np.float64), np.asarray(F, np.int32))
        parts = coacd.run_coacd(mesh, threshold=threshold, max_convex_hull=max_parts, seed=seed)
        conn.send([(np.asarray(v, np.float64), np.asarray(f, np.int64)) for v, f in parts])
    except Exception as exc:  # noqa: BLE001  (reported to the parent, which falls back to the hull)
        conn.send(f"{type(exc).__name__}: {exc}")
    finally:
        conn.close()
