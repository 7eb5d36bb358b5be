"""Runs Dem Bones (py-dem-bones) on an OBJ + NPY mesh sequence; prints RMSE and wall time.

Usage: dembones_run.py DIR BONES INFLUENCES ITERATIONS
Prints: `dembones rmse=<float> seconds=<float> bones=<int> rmse_native=<float>`; `seconds`
covers init() + compute() only; `rmse` is recomputed here from the returned weights and
transforms (root of the mean over frames and vertices of the squared Euclidean error),
`rmse_native` is Dem Bones' own rmse().
"""
import glob
import os
import sys
import time

import numpy as np
from py_dem_bones.portable import _prepare_solver, _read_skinning_result


def read_obj(path):
    verts, faces = [], []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    return np.array(verts, dtype=np.float64), faces


def main():
    d, bones, nnz, iters = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    rest, faces = read_obj(sorted(glob.glob(os.path.join(d, "*.obj")))[0])
    frames = np.load(sorted(glob.glob(os.path.join(d, "*.npy")))[0]).astype(np.float64)
    nf, nv, _ = frames.shape
    solver = _prepare_solver(rest, frames, bones, faces=faces, max_influences=nnz, iterations=iters)
    t0 = time.perf_counter()
    solver.init()
    solver.compute()
    secs = time.perf_counter() - t0
    res = _read_skinning_result(solver)
    w = res.weights  # (B, V)
    m = res.transforms  # (F, B, 4, 4)
    uh = np.concatenate([rest, np.ones((nv, 1))], axis=1)  # (V, 4)
    pred = np.einsum("fbrc,vc,bv->fvr", m[:, :, :3, :], uh, w)
    rmse = float(np.sqrt(np.mean(np.sum((pred - frames) ** 2, axis=2))))
    print(f"dembones rmse={rmse:.6e} seconds={secs:.3f} bones={solver.nB} rmse_native={solver.rmse():.6e}")


if __name__ == "__main__":
    main()
