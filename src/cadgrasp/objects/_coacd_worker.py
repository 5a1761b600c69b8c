"""CoACD in a child process: ``python -m cadgrasp.objects._coacd_worker IN.npz OUT.npz``.

A separate interpreter (not a multiprocessing child) because CoACD is native code that can crash on broken
meshes, must be stoppable when it exceeds its time budget, and must not re-run the caller's ``__main__`` (as
multiprocessing's spawn does). Imports only numpy and coacd, so it starts quickly."""

import sys

import numpy as np


def main(src: str, dst: str) -> None:
    import coacd

    z = np.load(src)
    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(z["V"], np.float64), np.asarray(z["F"], np.int32))
    extra = {}
    if "preprocess_mode" in z:  # "on": remesh watertight first (an open mesh); "auto": only a non-manifold one
        extra = {"preprocess_mode": str(z["preprocess_mode"]), "preprocess_resolution": int(z["preprocess_resolution"])}
    parts = coacd.run_coacd(
        mesh, threshold=float(z["threshold"]), max_convex_hull=int(z["max_parts"]), seed=int(z["seed"]), **extra
    )
    out = {}
    for k, (v, f) in enumerate(parts):
        out[f"V{k}"] = np.asarray(v, np.float64)
        out[f"F{k}"] = np.asarray(f, np.int64)
    np.savez(dst, n=len(parts), **out)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
