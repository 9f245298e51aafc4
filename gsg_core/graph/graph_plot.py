"""A top-down plan of the scene graph as a PNG (``gsg render graph MAP --out g.png``).

World x to the right, world y up (z up, seen from above). Each object is its box's footprint:
Assets sand, Standalone blue, Ordinary green (drawn last, on top). 'on' edges are arrows from the
object to the asset it stands on; 'in' edges are thin grey lines to the room badge at the top.
Labels ("label #id") sit on white plates, placed where they overlap no earlier label.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import networkx as nx
import numpy as np

from gsg_core.errors import MapFormatError
from gsg_core.graph.scene_graph import IN, ON, ROOM_ID, load_graph, node, object_ids
from gsg_core.io.atomic import atomic_write_bytes

# BGR
FILL = {"Asset": (170, 205, 230), "Standalone": (235, 205, 160), "Ordinary": (175, 225, 175)}
EDGE = {"Asset": (40, 90, 140), "Standalone": (150, 90, 30), "Ordinary": (40, 120, 40)}
UNKNOWN_FILL, UNKNOWN_EDGE = (210, 210, 210), (90, 90, 90)
ON_COLOR, IN_COLOR = (30, 60, 220), (185, 185, 185)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _graph_of(src: nx.DiGraph | str | Path) -> nx.DiGraph:
    if isinstance(src, nx.DiGraph):
        return src
    p = Path(src)
    if p.is_file():
        return load_graph(p)
    if p.is_dir():
        from gsg_core.graph.retrieval import read_query_map

        return read_query_map(p).graph
    raise MapFormatError(f"no map or scene graph at {p}")


class _Labels:
    """Greedy non-overlapping label placement."""

    def __init__(self, w: int, h: int) -> None:
        self.w, self.h, self.boxes = w, h, []

    def place(self, text: str, anchors: list[tuple[int, int]], scale: float) -> tuple:
        (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
        pad = 3
        bw, bh = tw + 2 * pad, th + base + 2 * pad
        for ax, ay in anchors:
            for dx, dy in ((0, 0), (0, -bh - 2), (0, bh + 2), (bw // 2 + 4, 0), (-bw // 2 - 4, 0),
                           (0, -2 * bh - 4), (0, 2 * bh + 4), (bw + 8, 0), (-bw - 8, 0),
                           (bw // 2 + 4, -bh - 2), (-bw // 2 - 4, bh + 2)):  # fmt: skip
                x0, y0 = ax - bw // 2 + dx, ay - bh // 2 + dy
                r = (x0, y0, x0 + bw, y0 + bh)
                if r[0] < 0 or r[1] < 0 or r[2] >= self.w or r[3] >= self.h:
                    continue
                if any(not (r[2] < b[0] or r[0] > b[2] or r[3] < b[1] or r[1] > b[3])
                       for b in self.boxes):  # fmt: skip
                    continue
                self.boxes.append(r)
                return r, (x0 + pad, y0 + pad + th)
        # nowhere free: overlap rather than hide the label (clamped into the image)
        ax, ay = anchors[0]
        x0 = min(max(ax - bw // 2, 0), self.w - bw - 1)
        y0 = min(max(ay - bh // 2, 0), self.h - bh - 1)
        r = (x0, y0, x0 + bw, y0 + bh)
        self.boxes.append(r)
        return r, (x0 + pad, y0 + pad + th)


def draw_graph(g: nx.DiGraph, width: int = 1400) -> np.ndarray:
    """[H, W, 3] uint8 BGR image of the plan."""
    ids = object_ids(g)
    nodes = [node(g, i) for i in ids]
    boxed = [
        n for n in nodes if np.all(np.isfinite(n.bbox_min)) and np.all(np.isfinite(n.bbox_max))
    ]
    if boxed:
        lo = np.min([n.bbox_min[:2] for n in boxed], axis=0) - 0.3
        hi = np.max([n.bbox_max[:2] for n in boxed], axis=0) + 0.3
    else:
        lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    span = np.maximum(hi - lo, 1e-3)
    pad, top, bottom = 30, 80, 70
    s = (width - 2 * pad) / span[0]
    s = min(s, 1600 / span[1])  # keep very deep rooms within a sane height
    height = int(math.ceil(span[1] * s)) + top + bottom
    width = int(math.ceil(span[0] * s)) + 2 * pad
    img = np.full((height, width, 3), 255, np.uint8)

    def px(x: float, y: float) -> tuple[int, int]:
        return int(round(pad + (x - lo[0]) * s)), int(round(top + (hi[1] - y) * s))

    cv2.rectangle(img, px(lo[0], hi[1]), px(hi[0], lo[1]), (120, 120, 120), 1, cv2.LINE_AA)
    room = (width // 2, 44)
    order = {"Asset": 0, "Standalone": 1, None: 1, "Ordinary": 2}
    boxed.sort(key=lambda n: (order.get(n.category, 1), -float(n.bbox_max[0] - n.bbox_min[0])))
    center_px = {}
    for n in boxed:
        center_px[n.id] = px(*((n.bbox_min[:2] + n.bbox_max[:2]) / 2))
    # 'in' edges first (under everything), then boxes, then 'on' arrows, then the labels
    for u, v, r in g.edges(data="relation"):
        if r == IN and v == ROOM_ID and u in center_px:
            cv2.line(img, center_px[u], room, IN_COLOR, 1, cv2.LINE_AA)
    for n in boxed:
        p0, p1 = px(n.bbox_min[0], n.bbox_max[1]), px(n.bbox_max[0], n.bbox_min[1])
        c = center_px[n.id]
        if p1[0] - p0[0] < 6:  # keep tiny objects visible
            p0, p1 = (c[0] - 3, p0[1]), (c[0] + 3, p1[1])
        if p1[1] - p0[1] < 6:
            p0, p1 = (p0[0], c[1] - 3), (p1[0], c[1] + 3)
        cv2.rectangle(img, p0, p1, FILL.get(n.category, UNKNOWN_FILL), -1)
        cv2.rectangle(img, p0, p1, EDGE.get(n.category, UNKNOWN_EDGE), 2, cv2.LINE_AA)
    labels = _Labels(width, height)
    labels.boxes.append((room[0] - 26, room[1] - 26, room[0] + 26, room[1] + 26))
    placed = {}
    for n in boxed:  # assets first (sorted above): their plates at the top of their box
        ymin, ymax = px(0, n.bbox_max[1])[1], px(0, n.bbox_min[1])[1]
        c = center_px[n.id]
        if n.category == "Ordinary":
            anchors = [(c[0], ymax + 12), (c[0], ymin - 12), c]
        else:
            anchors = [(c[0], ymin + 12), c, (c[0], ymax - 12)]
        placed[n.id] = labels.place(f"{n.label} #{n.id}", anchors, 0.5)
    for u, v, r in g.edges(data="relation"):
        if r == ON and u in center_px and v in center_px:
            a = center_px[u]
            if v in placed:  # point at the asset's name plate
                (x0, y0, x1, y1), _ = placed[v]
                b = ((x0 + x1) // 2, y1 if a[1] > y1 else y0)
            else:
                b = center_px[v]
            if a != b:
                tip = min(0.3, 12 / max(1.0, math.dist(a, b)))
                cv2.arrowedLine(img, a, b, ON_COLOR, 2, cv2.LINE_AA, tipLength=tip)
            cv2.circle(img, a, 4, ON_COLOR, -1, cv2.LINE_AA)
    for n in boxed:
        if n.id not in placed:
            continue
        (x0, y0, x1, y1), org = placed[n.id]
        cv2.rectangle(img, (x0, y0), (x1, y1), (255, 255, 255), -1)
        cv2.rectangle(img, (x0, y0), (x1, y1), EDGE.get(n.category, UNKNOWN_EDGE), 1)
        cv2.putText(img, f"{n.label} #{n.id}", org, FONT, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    # the room badge
    cv2.circle(img, room, 24, (90, 90, 90), -1, cv2.LINE_AA)
    (tw, _), _ = cv2.getTextSize("room", FONT, 0.5, 1)
    cv2.putText(img, "room", (room[0] - tw // 2, room[1] + 5), FONT, 0.5, (255, 255, 255), 1,
                cv2.LINE_AA)  # fmt: skip
    n_on = sum(1 for _, _, r in g.edges(data="relation") if r == ON)
    title = f"scene graph: {len(ids)} objects, {n_on} 'on' edges (top view: x right, y up)"
    cv2.putText(img, title, (pad, 24), FONT, 0.6, (40, 40, 40), 1, cv2.LINE_AA)
    _legend(img, pad, height - bottom + 20, s)
    return img


def _legend(img: np.ndarray, x: int, y: int, scale: float) -> None:
    for name in ("Asset", "Standalone", "Ordinary"):
        cv2.rectangle(img, (x, y), (x + 22, y + 14), FILL[name], -1)
        cv2.rectangle(img, (x, y), (x + 22, y + 14), EDGE[name], 2)
        cv2.putText(img, name, (x + 28, y + 12), FONT, 0.5, (40, 40, 40), 1, cv2.LINE_AA)
        x += 28 + cv2.getTextSize(name, FONT, 0.5, 1)[0][0] + 20
    cv2.arrowedLine(img, (x, y + 7), (x + 30, y + 7), ON_COLOR, 2, cv2.LINE_AA, tipLength=0.4)
    cv2.putText(img, "on", (x + 36, y + 12), FONT, 0.5, (40, 40, 40), 1, cv2.LINE_AA)
    x += 70
    cv2.line(img, (x, y + 7), (x + 30, y + 7), IN_COLOR, 1, cv2.LINE_AA)
    cv2.putText(img, "in (room)", (x + 36, y + 12), FONT, 0.5, (40, 40, 40), 1, cv2.LINE_AA)
    x += 130
    bar = int(round(scale))  # 1 m
    if x + bar + 40 < img.shape[1]:
        cv2.line(img, (x, y + 7), (x + bar, y + 7), (40, 40, 40), 2)
        cv2.putText(img, "1 m", (x + bar + 6, y + 12), FONT, 0.5, (40, 40, 40), 1, cv2.LINE_AA)


def render_graph_png(map_dir_or_graph: nx.DiGraph | str | Path, out_path: str | Path,
                     width: int = 1400) -> Path:  # fmt: skip
    """Draw the scene graph of a map folder, a scene_graph.json file or a graph; write the PNG
    atomically; return its path."""
    img = draw_graph(_graph_of(map_dir_or_graph), width)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise MapFormatError(f"could not encode the graph picture for {out_path}")
    return atomic_write_bytes(out_path, buf.tobytes())
