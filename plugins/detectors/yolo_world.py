"""The ``yolo_world`` detector: a YOLO-World (v2) ONNX export with the classes baked in, run with
onnxruntime.

Expected file (docs/models.md shows the ultralytics export commands):

- one input (ultralytics names it ``images``): float32 [1,3,S,S], RGB in [0,1], the image
  letterboxed into S x S (aspect kept, centred, padded with 114/255);
- one output, either raw: [1, 4+nc, N] with (cx, cy, w, h) in input pixels followed by nc
  per-class scores after the sigmoid, or with NMS built in (``nms=True`` export): [1, K, 6] with
  (x0, y0, x1, y1, score, class) in input pixels;
- class names in the model's custom metadata ``names`` (ultralytics writes ``str()`` of a python
  dict ``{0: 'cup', ...}``), or given in the config.

Decoding: each of the N candidates keeps its best class (as ultralytics' own NMS does), candidates
below ``score_threshold`` are dropped, then greedy NMS per class at ``nms_iou``, then the boxes are
mapped from the letterboxed input back to the image and clipped to it.
"""

from __future__ import annotations

import ast
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from gsg_core.errors import ModelError, ShapeError
from gsg_core.onnx_session import open_onnx_session
from gsg_core.registry import PluginSpec, requires_modules
from gsg_core.types import Detection, Frame

log = logging.getLogger(__name__)

DOCS = "docs/models.md"
PAD_VALUE = 114
"""Letterbox padding, as ultralytics pads (114 of 255)."""
EXPECTED = (
    "input 'images' float32 [1,3,S,S] (RGB 0-1, letterboxed); output [1,4+nc,N] "
    "(cx,cy,w,h in input pixels + nc sigmoid class scores) or [1,K,6] (x0,y0,x1,y1,score,class)"
)


@dataclass
class YoloWorldConfig:
    """Options of the ``yolo_world`` detector."""

    model: Path = Path("models/yolov8s-worldv2.onnx")
    """The ONNX export (docs/models.md)."""
    classes: list[str] = field(default_factory=list)
    """Class names in the order the model was exported with; empty = the model's metadata."""
    score_threshold: float = 0.1
    """Candidates with a lower class score are dropped (YOLO-World scores run low)."""
    nms_iou: float = 0.5
    """IoU above which the lower-scored box of the same class is suppressed."""
    class_agnostic_nms: bool = False
    """Suppress overlapping boxes across classes too."""
    max_detections: int = 100
    """At most this many detections per frame (highest scores first)."""
    input_size: int | None = None
    """Letterbox size S for a model with a dynamic input; None = the model's (or 640)."""
    output_format: Literal["auto", "raw", "nms"] = "auto"
    """'raw' [1,4+nc,N], 'nms' [1,K,6], or 'auto' = tell from the output shape."""
    min_box_area: float = 0.0
    """Boxes smaller than this (pixels of the original image) are dropped."""
    providers: list[str] = field(default_factory=list)
    """onnxruntime execution providers in order; empty = CUDA where available, then CPU."""
    threads: int = 0
    """onnxruntime intra-op threads; 0 = onnxruntime's default."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"score_threshold must be in [0, 1], got {self.score_threshold}")
        if not 0.0 < self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou must be in (0, 1], got {self.nms_iou}")
        if self.max_detections < 1:
            raise ValueError(f"max_detections must be >= 1, got {self.max_detections}")
        if self.input_size is not None and (self.input_size < 32 or self.input_size % 32):
            raise ValueError(f"input_size must be a multiple of 32, got {self.input_size}")


# ---------------------------------------------------------------------------------------------
# plain functions


@dataclass(frozen=True)
class Letterbox:
    """How an image was placed into the S x S network input: input = image * scale + pad."""

    scale: float
    pad_x: int
    pad_y: int
    size: int


def letterbox(rgb: np.ndarray, size: int) -> tuple[np.ndarray, Letterbox]:
    """rgb [H,W,3] uint8 -> (input [1,3,S,S] float32 RGB 0-1, placement).

    The image is resized by ``min(S/W, S/H)`` (bilinear), centred, and padded with 114/255.
    """
    h, w = rgb.shape[:2]
    r = min(size / w, size / h)
    nw, nh = min(size, max(1, round(w * r))), min(size, max(1, round(h * r)))
    px, py = (size - nw) // 2, (size - nh) // 2
    canvas = np.full((size, size, 3), PAD_VALUE, dtype=np.uint8)
    resized = (
        rgb if (nw, nh) == (w, h) else cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)
    )
    canvas[py : py + nh, px : px + nw] = resized
    x = canvas.astype(np.float32).transpose(2, 0, 1)[None] / 255.0
    # the effective scale per axis differs from r by rounding; use the mean for the way back
    scale = 0.5 * (nw / w + nh / h)
    return np.ascontiguousarray(x), Letterbox(scale, px, py, size)


def unletterbox(boxes: np.ndarray, lb: Letterbox, width: int, height: int) -> np.ndarray:
    """[K,4] x0,y0,x1,y1 in network-input pixels -> [K,4] float32 in image pixels, clipped."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4).copy()
    b[:, [0, 2]] = (b[:, [0, 2]] - lb.pad_x) / lb.scale
    b[:, [1, 3]] = (b[:, [1, 3]] - lb.pad_y) / lb.scale
    b[:, [0, 2]] = b[:, [0, 2]].clip(0, width)
    b[:, [1, 3]] = b[:, [1, 3]].clip(0, height)
    return b.astype(np.float32)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[A,4] x [B,4] xyxy -> [A,B] IoU."""
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0, None), axis=1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0, None), axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Greedy non-maximum suppression. boxes [K,4] xyxy, scores [K] -> kept indices, best first."""
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        if order.size == 1:
            break
        ious = box_iou(boxes[i : i + 1], boxes[order[1:]])[0]
        order = order[1:][ious <= iou]
    return np.asarray(keep, dtype=np.int64)


def batched_nms(
    boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, iou: float
) -> np.ndarray:
    """NMS within each class; kept indices sorted by score, best first."""
    keep = [
        idx[nms(boxes[idx], scores[idx], iou)]
        for c in np.unique(classes)
        for idx in [np.flatnonzero(classes == c)]
    ]
    if not keep:
        return np.zeros(0, dtype=np.int64)
    k = np.concatenate(keep)
    return k[np.argsort(-scores[k], kind="stable")]


def decode_raw(
    pred: np.ndarray, score_threshold: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """pred [4+nc, N] -> (boxes [K,4] xyxy input px, scores [K], classes [K]) above threshold."""
    scores_all = pred[4:]
    cls = np.argmax(scores_all, axis=0)
    score = scores_all[cls, np.arange(pred.shape[1])]
    sel = score >= score_threshold
    cx, cy, w, h = pred[0, sel], pred[1, sel], pred[2, sel], pred[3, sel]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    return boxes.astype(np.float32), score[sel].astype(np.float32), cls[sel].astype(np.int64)


def decode_nms(
    pred: np.ndarray, score_threshold: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """pred [K,6] (x0,y0,x1,y1,score,class) -> (boxes, scores, classes) above threshold."""
    sel = pred[:, 4] >= score_threshold
    p = pred[sel]
    return (
        p[:, :4].astype(np.float32),
        p[:, 4].astype(np.float32),
        np.rint(p[:, 5]).astype(np.int64),
    )


def parse_names(text: str) -> list[str]:
    """Class names from ultralytics' ``names`` metadata: a python dict literal {0: 'a', ...} (or
    a list literal). Parsed with ast.literal_eval, never eval. ValueError when malformed."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError) as exc:
        raise ValueError(f"metadata 'names' is not a python literal: {exc}") from None
    if isinstance(value, dict):
        keys = sorted(value)
        if keys != list(range(len(keys))):
            raise ValueError(f"metadata 'names' keys must be 0..n-1, got {keys[:5]}...")
        return [str(value[k]) for k in keys]
    if isinstance(value, (list, tuple)):
        return [str(v) for v in value]
    raise ValueError(f"metadata 'names' must be a dict or list, got {type(value).__name__}")


def output_kind(shape: tuple[int, ...], nc: int | None, fmt: str) -> str:
    """'raw' or 'nms' for an output of ``shape`` (batch first); ShapeError when it is neither."""
    if len(shape) != 3 or shape[0] != 1:
        raise ShapeError(f"output shape {list(shape)} is neither [1,4+nc,N] nor [1,K,6]")
    if fmt in ("raw", "nms"):
        ok = (shape[1] > 4) if fmt == "raw" else (shape[2] == 6)
        if not ok:
            raise ShapeError(f"output shape {list(shape)} does not fit output_format '{fmt}'")
        return fmt
    raw = shape[1] > 4 and (nc is None or shape[1] == 4 + nc)
    with_nms = shape[2] == 6
    if raw and with_nms:
        raise ShapeError(
            f"output shape {list(shape)} could be [1,4+nc,N] or [1,K,6]: set "
            "detector.output_format to 'raw' or 'nms'"
        )
    if not (raw or with_nms):
        raise ShapeError(f"output shape {list(shape)} is neither [1,4+{nc},N] nor [1,K,6]")
    return "raw" if raw else "nms"


def onnx_session(path: Path, providers: list[str], threads: int, what: str) -> Any:
    """An onnxruntime session for ``path``; ModelError naming the file when it cannot load."""
    return open_onnx_session(
        path,
        providers,
        threads,
        missing=f"{what} model file not found: {path}. Expected {EXPECTED}; see {DOCS} "
        "for the export commands",
        unloadable=f"{what}: cannot load {path} with onnxruntime: {{error}}. "
        f"Expected {EXPECTED}; see {DOCS}",
    )


# ---------------------------------------------------------------------------------------------
# the plugin


class YoloWorldDetector:
    """YOLO-World through onnxruntime (see the module docstring for the file it expects)."""

    def __init__(self, cfg: YoloWorldConfig) -> None:
        self.cfg = cfg
        path = Path(cfg.model)
        self.session = onnx_session(path, cfg.providers, cfg.threads, "yolo_world")

        def bad(why: str) -> ModelError:
            return ModelError(f"yolo_world: {path}: {why}. Expected {EXPECTED}; see {DOCS}")

        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1:
            raise bad(
                f"has {len(inputs)} inputs ({', '.join(i.name for i in inputs)}), expected one"
            )
        inp = inputs[0]
        channels = inp.shape[1] if len(inp.shape) == 4 else None
        if (
            inp.type != "tensor(float)"
            or len(inp.shape) != 4
            or channels not in (3, None)
            and isinstance(channels, int)
        ):
            raise bad(f"input '{inp.name}' is {inp.type} {inp.shape}")
        if not outputs or len(outputs[0].shape) != 3:
            raise bad(f"first output is {outputs[0].shape if outputs else 'missing'}")
        self.input_name = inp.name
        self.size = self._input_size(inp.shape, bad)
        meta = self.session.get_modelmeta().custom_metadata_map or {}
        self.names = list(cfg.classes)
        if not self.names and "names" in meta:
            try:
                self.names = parse_names(meta["names"])
            except ValueError as exc:
                raise bad(str(exc)) from None
        if not self.names:
            raise bad(
                "has no 'names' metadata and detector.classes is empty; list the classes "
                "the model was exported with in detector.classes"
            )
        out_shape = tuple(d if isinstance(d, int) else -1 for d in outputs[0].shape)
        if out_shape[2] != 6 and out_shape[1] > 0 and out_shape[1] - 4 != len(self.names):
            raise bad(
                f"output {list(outputs[0].shape)} has {out_shape[1] - 4} classes but "
                f"{len(self.names)} class names are given"
            )
        log.info(
            "yolo_world: %s, input %s %dx%d, %d classes",
            path,
            inp.name,
            self.size,
            self.size,
            len(self.names),
        )

    def _input_size(self, shape: list, bad) -> int:
        h, w = shape[2], shape[3]
        static = isinstance(h, int) and isinstance(w, int) and h > 0 and w > 0
        if static:
            if h != w:
                raise bad(f"input is {h}x{w}; only square inputs are supported")
            if self.cfg.input_size is not None and self.cfg.input_size != h:
                raise bad(
                    f"input is fixed at {h}x{w} but detector.input_size is {self.cfg.input_size}"
                )
            return int(h)
        if self.cfg.input_size is not None:
            return self.cfg.input_size
        meta = self.session.get_modelmeta().custom_metadata_map or {}
        try:
            imgsz = ast.literal_eval(meta.get("imgsz", "None"))
        except (ValueError, SyntaxError):
            imgsz = None
        if isinstance(imgsz, (list, tuple)) and imgsz and isinstance(imgsz[0], int):
            return int(imgsz[0])
        return 640

    def detect(self, frame: Frame) -> list[Detection]:
        x, lb = letterbox(frame.rgb, self.size)
        out = self.session.run(None, {self.input_name: x})[0]
        try:
            kind = output_kind(tuple(out.shape), len(self.names), self.cfg.output_format)
        except ShapeError as exc:
            raise ModelError(
                f"yolo_world: {self.cfg.model}: {exc}. Expected {EXPECTED}; see {DOCS}"
            ) from None
        pred = out[0].astype(np.float32)
        if kind == "raw":
            boxes, scores, cls = decode_raw(pred, self.cfg.score_threshold)
            if self.cfg.class_agnostic_nms:
                keep = nms(boxes, scores, self.cfg.nms_iou)
            else:
                keep = batched_nms(boxes, scores, cls, self.cfg.nms_iou)
        else:
            boxes, scores, cls = decode_nms(pred, self.cfg.score_threshold)
            keep = (
                nms(boxes, scores, self.cfg.nms_iou)
                if self.cfg.class_agnostic_nms
                else np.argsort(-scores, kind="stable")
            )
        keep = keep[: self.cfg.max_detections]
        boxes = unletterbox(boxes[keep], lb, frame.camera.width, frame.camera.height)
        dets = []
        for b, s, c in zip(boxes, scores[keep], cls[keep], strict=True):
            if not 0 <= c < len(self.names):
                raise ModelError(
                    f"yolo_world: {self.cfg.model} reported class {c} but only "
                    f"{len(self.names)} class names are known"
                )
            if (b[2] - b[0]) * (b[3] - b[1]) <= max(self.cfg.min_box_area, 0.0):
                continue
            dets.append(
                Detection(box=b, label=self.names[c], score=float(s), extras={"class_id": float(c)})
            )
        return dets


PLUGIN_SPECS = [
    PluginSpec(
        "yolo_world",
        "detector",
        YoloWorldConfig,
        YoloWorldDetector,
        "YOLO-World open-vocabulary boxes from an ONNX export (onnxruntime)",
        available=requires_modules("onnxruntime", extra="onnx"),
    ),
]
