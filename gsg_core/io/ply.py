"""Binary little-endian PLY for the Gaussian map (3DGS-compatible vertex fields + gsg extras).

One vertex per Gaussian with the fields (in this order)::

    x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 opacity scale_0 scale_1 scale_2 rot_0 rot_1 rot_2 rot_3
    object_id feat_0 feat_1 feat_2

all float32 except ``object_id`` (int32). ``f_dc = (rgb - 0.5) / C0`` with C0 = 0.28209479 (the
degree-0 spherical-harmonic constant), ``opacity`` is the logit, ``scale_k`` = log radius (the
same on all three axes: isotropic), ``rot`` = (1, 0, 0, 0), normals 0. Splat viewers that read 3DGS
files therefore open it as it is; they ignore the extra properties.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from gsg_core.errors import MapFormatError
from gsg_core.gaussians import Gaussians

SH_C0 = 0.28209479177387814

FIELDS: tuple[tuple[str, str], ...] = (
    *((n, "f4") for n in ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2")),
    ("opacity", "f4"),
    *((f"scale_{i}", "f4") for i in range(3)),
    *((f"rot_{i}", "f4") for i in range(4)),
    ("object_id", "i4"),
    *((f"feat_{i}", "f4") for i in range(3)),
)

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_NP_TO_PLY = {"f4": "float", "i4": "int"}


def gaussians_to_records(g: Gaussians) -> np.ndarray:
    """[N] structured array with FIELDS from a Gaussians (detached, on the CPU)."""
    n = len(g)
    rec = np.zeros(n, dtype=[(name, "<" + t) for name, t in FIELDS])
    means = g.means.detach().cpu().numpy()
    for i, a in enumerate("xyz"):
        rec[a] = means[:, i]
    colors = g.colors.detach().cpu().numpy()
    for i in range(3):
        rec[f"f_dc_{i}"] = (colors[:, i] - 0.5) / SH_C0
    rec["opacity"] = g.opacity_logits.detach().cpu().numpy()
    log_r = g.log_radii.detach().cpu().numpy()
    for i in range(3):
        rec[f"scale_{i}"] = log_r
    rec["rot_0"] = 1.0
    ids = g.object_ids.detach().cpu().numpy()
    if n and (ids.max() > np.iinfo(np.int32).max or ids.min() < np.iinfo(np.int32).min):
        raise MapFormatError("object ids do not fit int32")
    rec["object_id"] = ids.astype(np.int32)
    feats = g.features.detach().cpu().numpy()
    for i in range(3):
        rec[f"feat_{i}"] = feats[:, i]
    return rec


def write_ply(path: str | Path, g: Gaussians) -> None:
    """Write ``g`` as binary little-endian PLY (not atomic by itself: see gsg_core.io.store)."""
    rec = gaussians_to_records(g)
    header = ["ply", "format binary_little_endian 1.0", "comment gsg map v1",
              f"element vertex {len(rec)}"]  # fmt: skip
    header += [f"property {_NP_TO_PLY[t]} {name}" for name, t in FIELDS]
    header.append("end_header")
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(rec.tobytes())


def _vertex_count(text: str, where: str) -> int:
    """The count of an ``element vertex N`` header line: a non-negative integer."""
    try:
        count = int(text)
    except ValueError:
        count = -1
    if count < 0:
        raise MapFormatError(
            f"{where}: 'element vertex {text}': the vertex count must be a non-negative integer"
        )
    return count


def _parse_header(data: bytes, where: str) -> tuple[int, np.dtype, int]:
    """(vertex count, structured dtype of a vertex, byte offset of the body)."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MapFormatError(f"{where}: not a PLY file (no 'ply' magic or no end_header)")
    nl = data.find(b"\n", end)
    if nl < 0:
        raise MapFormatError(f"{where}: header is not terminated by a newline")
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = next((w[1] for w in map(str.split, lines) if len(w) > 1 and w[0] == "format"), None)
    if fmt != "binary_little_endian":
        raise MapFormatError(f"{where}: format must be binary_little_endian, got {fmt!r}")
    count, props, element = None, [], None
    for ln in lines:
        parts = ln.split()
        if not parts:
            continue
        if parts[0] in ("element", "property") and len(parts) < 3:
            raise MapFormatError(f"{where}: malformed header line {ln.strip()!r}")
        if parts[0] == "element":
            element = parts[1]
            if element == "vertex":
                count = _vertex_count(parts[2], where)
            elif count is not None:
                raise MapFormatError(f"{where}: elements after 'vertex' are not supported")
        elif parts[0] == "property" and element == "vertex":
            if parts[1] == "list":
                raise MapFormatError(f"{where}: list properties are not supported")
            if parts[1] not in _PLY_TYPES:
                raise MapFormatError(f"{where}: unknown property type {parts[1]!r}")
            props.append((parts[2], "<" + _PLY_TYPES[parts[1]]))
    if count is None:
        raise MapFormatError(f"{where}: no 'element vertex' in the header")
    return count, np.dtype(props), nl + 1


def read_ply(path: str | Path) -> Gaussians:
    """Read a PLY written by :func:`write_ply` (property order may differ; all FIELDS needed
    except the normals and rot, which are ignored). MapFormatError names what is wrong."""
    path = Path(path)
    where = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MapFormatError(f"{where}: cannot read: {exc}") from None
    count, dtype, off = _parse_header(data, where)
    missing = [n for n, _ in FIELDS if n not in dtype.names and not n.startswith(("n", "rot"))]
    if missing:
        raise MapFormatError(f"{where}: vertex properties missing: {', '.join(missing)}")
    need = count * dtype.itemsize
    if len(data) - off < need:
        raise MapFormatError(
            f"{where}: truncated: header says {count} vertices ({need} bytes), "
            f"body has {len(data) - off} bytes"
        )
    rec = np.frombuffer(data, dtype=dtype, count=count, offset=off)

    def col(*names: str) -> torch.Tensor:
        a = np.stack([rec[n].astype(np.float32) for n in names], -1)
        return torch.from_numpy(np.ascontiguousarray(a))

    for name in dtype.names:
        if rec[name].dtype.kind == "f" and not np.all(np.isfinite(rec[name])):
            raise MapFormatError(f"{where}: property {name} has NaN or inf values")
    scales = col("scale_0", "scale_1", "scale_2")
    # isotropic files repeat one value; an anisotropic 3DGS file gets the mean log scale
    iso = bool((scales == scales[:, :1]).all())
    return Gaussians(
        means=col("x", "y", "z"),
        log_radii=scales[:, 0].clone() if iso else scales.mean(-1),
        opacity_logits=col("opacity")[:, 0],
        colors=col("f_dc_0", "f_dc_1", "f_dc_2") * SH_C0 + 0.5,
        features=col("feat_0", "feat_1", "feat_2"),
        object_ids=torch.from_numpy(rec["object_id"].astype(np.int64)),
    )
