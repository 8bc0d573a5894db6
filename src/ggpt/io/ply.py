"""Binary PLY point clouds with RGB and optional scalar fields."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None,
              scalars: dict[str, np.ndarray] | None = None) -> Path:
    """Write a binary little-endian PLY.

    Args:
        points: (P, 3) float.
        colors: (P, 3) float in [0, 1] or uint8, optional.
        scalars: name -> (P,) float fields (e.g. confidence, error), optional.
    """
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    p = points.shape[0]
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    cols = {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2]}
    if colors is not None:
        c = np.asarray(colors).reshape(-1, 3)
        if c.shape[0] != p:
            raise ValueError(f"write_ply: {c.shape[0]} colours for {p} points")
        c8 = c if c.dtype == np.uint8 else (np.clip(c, 0, 1) * 255 + 0.5).astype(np.uint8)
        for i, name in enumerate(("red", "green", "blue")):
            fields.append((name, "u1"))
            cols[name] = c8[:, i]
    for name, v in (scalars or {}).items():
        v = np.asarray(v, dtype=np.float32).reshape(-1)
        if v.shape[0] != p:
            raise ValueError(f"write_ply: scalar '{name}' has {v.shape[0]} values for {p} points")
        fields.append((name, "f4"))
        cols[name] = v
    arr = np.empty(p, dtype=[(n, "<" + t) for n, t in fields])
    for n, _ in fields:
        arr[n] = cols[n]
    kinds = {"f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {p}"]
    header += [f"property {kinds[t]} {n}" for n, t in fields] + ["end_header"]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(arr.tobytes())
    return path


def read_ply(path: str | Path) -> dict[str, np.ndarray]:
    """Read a binary little-endian PLY written by ``write_ply`` into field -> array."""
    with open(path, "rb") as f:
        header = []
        while True:
            line = f.readline().decode("ascii").strip()
            header.append(line)
            if line == "end_header":
                break
        if "format binary_little_endian 1.0" not in header:
            raise ValueError(f"{path}: only binary little-endian PLY is supported")
        n = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
        kinds = {"float": "<f4", "uchar": "u1", "double": "<f8", "int": "<i4"}
        dt = [(h.split()[2], kinds[h.split()[1]]) for h in header if h.startswith("property")]
        data = np.frombuffer(f.read(), dtype=dt, count=n)
    return {name: data[name] for name, _ in dt}
