"""The ``sam`` segmenter: box-prompted masks from a SAM-style encoder + decoder ONNX pair,
run with onnxruntime. SAM (ViT-H/L/B) and MobileSAM exports with the same interface work alike.

Expected files (docs/models.md shows how to export them):

- encoder, one input, told apart by its rank (the input's *name* differs between exports, e.g.
  ``image``, ``images``, ``x``, ``input_image``, so it is read from the session):
  - rank 4, float32 [1,3,1024,1024]: the image resized so its long side is 1024 (bilinear),
    normalised with SAM's pixel mean (123.675, 116.28, 103.53) and std (58.395, 57.12, 57.375),
    and zero-padded at the right and bottom to 1024 x 1024 (segment-anything's own
    ``image_encoder``, or samexporter without ``--use-preprocess``);
  - rank 3, float32 [h,w,3]: the resized RGB image, 0-255, with normalisation and padding done
    inside the model (samexporter ``--use-preprocess``);
  - first output: image_embeddings [1,256,64,64].
- decoder with segment-anything's ONNX interface (``scripts/export_onnx_model.py``): inputs
  ``image_embeddings`` [1,256,64,64], ``point_coords`` [1,N,2], ``point_labels`` [1,N],
  ``mask_input`` [1,1,256,256], ``has_mask_input`` [1], ``orig_im_size`` [2]; outputs ``masks``,
  ``iou_predictions``, ``low_res_masks`` [1,M,256,256].

Per detection the prompt is SAM's box prompt: ``point_coords`` [1,2,2] = the box's top-left and
bottom-right corners, ``point_labels`` [1,2] = (2, 3), the coordinates mapped into the resized
1024 frame as segment-anything's ``ResizeLongestSide.apply_coords`` maps them (x by new_w / w, y
by new_h / h). No padding point: SAM's prompt encoder appends the (0, 0) point labelled -1 only
when a prompt has no box (segment-anything's ONNX example adds it to point-only prompts). The
plugin reads ``low_res_masks`` and
does the post-processing itself (upscale to 1024 x 1024, crop the padding, resize to the image,
logits > ``mask_threshold``), because the decoder's own ``masks`` output is traced for one aspect
ratio in many exports.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from gsg_core.errors import ModelError
from gsg_core.onnx_session import open_onnx_session
from gsg_core.registry import PluginSpec, requires_modules
from gsg_core.types import Detection, Frame

log = logging.getLogger(__name__)

DOCS = "docs/models.md"
PIXEL_MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)
PIXEL_STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)
DECODER_INPUTS = (
    "image_embeddings",
    "point_coords",
    "point_labels",
    "mask_input",
    "has_mask_input",
    "orig_im_size",
)
ENCODER_EXPECTED = (
    "one input, float32 [1,3,1024,1024] (normalised, padded) or [h,w,3] (0-255, preprocessing "
    "inside); output image_embeddings [1,256,64,64]"
)
DECODER_EXPECTED = (
    "inputs " + ", ".join(DECODER_INPUTS) + "; outputs masks, iou_predictions, low_res_masks "
    "[1,M,256,256] (segment-anything's scripts/export_onnx_model.py)"
)


@dataclass
class SamConfig:
    """Options of the ``sam`` segmenter."""

    encoder: Path = Path("models/sam_vit_h_encoder.onnx")
    """Image-encoder ONNX file (docs/models.md)."""
    decoder: Path = Path("models/sam_vit_h_decoder.onnx")
    """Prompt-encoder + mask-decoder ONNX file with segment-anything's export interface."""
    mask_threshold: float = 0.0
    """A pixel is in the mask where the upscaled logit is above this (SAM's own threshold: 0)."""
    mask_choice: Literal["first", "best_iou"] = "first"
    """With several masks out (M > 1): 'first' = SAM's single-mask output, which SAM itself picks
    for box prompts; 'best_iou' = the one with the highest predicted IoU."""
    image_size: int = 1024
    """Long side of the encoder input (1024 for SAM and MobileSAM)."""
    providers: list[str] = field(default_factory=list)
    """onnxruntime execution providers in order; empty = CUDA where available, then CPU."""
    threads: int = 0
    """onnxruntime intra-op threads; 0 = onnxruntime's default."""

    def __post_init__(self) -> None:
        if self.image_size < 64:
            raise ValueError(f"image_size must be >= 64, got {self.image_size}")


# ---------------------------------------------------------------------------------------------
# plain functions


def resize_shape(h: int, w: int, long_side: int = 1024) -> tuple[int, int]:
    """(new_h, new_w) with the long side scaled to ``long_side``, rounded as SAM rounds."""
    s = long_side / max(h, w)
    return int(h * s + 0.5), int(w * s + 0.5)


def resize_long_side(rgb: np.ndarray, long_side: int = 1024) -> np.ndarray:
    """[H,W,3] uint8 -> [h,w,3] uint8 with the long side = ``long_side`` (bilinear)."""
    nh, nw = resize_shape(rgb.shape[0], rgb.shape[1], long_side)
    return cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)


def preprocess_nchw(resized: np.ndarray, long_side: int = 1024) -> np.ndarray:
    """[h,w,3] uint8 resized image -> [1,3,L,L] float32, SAM-normalised, zero-padded right/bottom."""
    x = (resized.astype(np.float32) - PIXEL_MEAN) / PIXEL_STD
    out = np.zeros((1, 3, long_side, long_side), dtype=np.float32)
    out[0, :, : x.shape[0], : x.shape[1]] = x.transpose(2, 0, 1)
    return out


def box_prompt(
    box: np.ndarray, orig_hw: tuple[int, int], long_side: int = 1024
) -> tuple[np.ndarray, np.ndarray]:
    """Box x0,y0,x1,y1 (image pixels) -> SAM's box prompt: point_coords [1,2,2] float32 (the two
    corners in the L-frame: x * new_w / w, y * new_h / h with (new_h, new_w) =
    :func:`resize_shape`) and point_labels [1,2] float32 = (2, 3). A box prompt has no padding
    point (SAM adds the (0, 0) point labelled -1 only to prompts without a box)."""
    h, w = orig_hw
    nh, nw = resize_shape(h, w, long_side)
    x0, y0, x1, y1 = np.asarray(box, dtype=np.float64)
    coords = np.array([[[x0, y0], [x1, y1]]], dtype=np.float64)
    coords[..., 0] *= nw / w
    coords[..., 1] *= nh / h
    labels = np.array([[2.0, 3.0]], dtype=np.float32)
    return coords.astype(np.float32), labels


def upscale_logits(
    low_res: np.ndarray, orig_hw: tuple[int, int], long_side: int = 1024
) -> np.ndarray:
    """low_res [256,256] logits -> [H,W] float32 logits: bilinear to L x L, crop the padding,
    bilinear to the original size (segment-anything's postprocess_masks)."""
    h, w = orig_hw
    nh, nw = resize_shape(h, w, long_side)
    up = cv2.resize(
        low_res.astype(np.float32), (long_side, long_side), interpolation=cv2.INTER_LINEAR
    )
    return cv2.resize(up[:nh, :nw], (w, h), interpolation=cv2.INTER_LINEAR)


def _session(path: Path, cfg: SamConfig, what: str, expected: str) -> Any:
    return open_onnx_session(
        path,
        cfg.providers,
        cfg.threads,
        missing=f"sam: {what} model file not found: {path}. Expected {expected}; see {DOCS} for "
        "the export commands",
        unloadable=f"sam: cannot load the {what} {path} with onnxruntime: {{error}}. "
        f"Expected {expected}; see {DOCS}",
    )


# ---------------------------------------------------------------------------------------------
# the plugin


class SamSegmenter:
    """Box-prompted SAM masks (see the module docstring for the files it expects)."""

    def __init__(self, cfg: SamConfig) -> None:
        self.cfg = cfg
        self.L = cfg.image_size
        enc_path, dec_path = Path(cfg.encoder), Path(cfg.decoder)
        self.encoder = _session(enc_path, cfg, "encoder", ENCODER_EXPECTED)
        self.decoder = _session(dec_path, cfg, "decoder", DECODER_EXPECTED)

        inputs = self.encoder.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) not in (3, 4):
            got = ", ".join(f"{i.name} {i.shape}" for i in inputs)
            raise ModelError(
                f"sam: encoder {enc_path} has inputs [{got}]. Expected {ENCODER_EXPECTED}; see {DOCS}"
            )
        self.enc_input = inputs[0].name
        self.enc_layout = "nchw" if len(inputs[0].shape) == 4 else "hwc"
        if self.enc_layout == "nchw":
            _, c, h, w = inputs[0].shape
            if (isinstance(c, int) and c != 3) or (
                isinstance(h, int) and isinstance(w, int) and (h, w) != (self.L, self.L)
            ):
                raise ModelError(
                    f"sam: encoder {enc_path} input '{self.enc_input}' is {inputs[0].shape}, "
                    f"expected [1,3,{self.L},{self.L}] (segmenter.image_size={self.L}); see {DOCS}"
                )
        log.info(
            "sam: encoder %s takes '%s' as %s (%s)",
            enc_path,
            self.enc_input,
            self.enc_layout,
            "normalised and padded here" if self.enc_layout == "nchw" else "preprocessing inside",
        )

        dec_inputs = {i.name: i for i in self.decoder.get_inputs()}
        missing = [n for n in DECODER_INPUTS if n not in dec_inputs]
        outputs = [o.name for o in self.decoder.get_outputs()]
        if missing or "low_res_masks" not in outputs:
            raise ModelError(
                f"sam: decoder {dec_path} has inputs [{', '.join(dec_inputs)}] and outputs "
                f"[{', '.join(outputs)}]. Expected {DECODER_EXPECTED}; see {DOCS}"
            )
        self.dec_outputs = outputs
        mshape = dec_inputs["mask_input"].shape
        self.mask_input_hw = tuple(
            d if isinstance(d, int) and d > 0 else 256 for d in (list(mshape) + [256, 256])[2:4]
        )

    def encode(self, rgb: np.ndarray) -> np.ndarray:
        """[H,W,3] uint8 -> image embeddings, e.g. [1,256,64,64] float32."""
        resized = resize_long_side(rgb, self.L)
        if self.enc_layout == "nchw":
            x = preprocess_nchw(resized, self.L)
        else:
            x = resized.astype(np.float32)
        emb = self.encoder.run(None, {self.enc_input: x})[0]
        if emb.ndim != 4 or emb.shape[0] != 1:
            raise ModelError(
                f"sam: encoder {self.cfg.encoder} returned {list(emb.shape)}, expected "
                f"image_embeddings [1,256,64,64]; see {DOCS}"
            )
        return emb.astype(np.float32, copy=False)

    def mask_logits(
        self, emb: np.ndarray, box: np.ndarray, orig_hw: tuple[int, int]
    ) -> tuple[np.ndarray, float]:
        """One box -> ([H,W] float32 logits, predicted IoU)."""
        coords, labels = box_prompt(box, orig_hw, self.L)
        feeds = {
            "image_embeddings": emb,
            "point_coords": coords,
            "point_labels": labels,
            "mask_input": np.zeros((1, 1, *self.mask_input_hw), dtype=np.float32),
            "has_mask_input": np.zeros(1, dtype=np.float32),
            "orig_im_size": np.array(orig_hw, dtype=np.float32),
        }
        outs = dict(zip(self.dec_outputs, self.decoder.run(None, feeds), strict=True))
        low = outs["low_res_masks"]
        if low.ndim != 4 or low.shape[0] != 1:
            raise ModelError(
                f"sam: decoder {self.cfg.decoder} returned low_res_masks {list(low.shape)}, "
                f"expected [1,M,256,256]; see {DOCS}"
            )
        ious = np.asarray(outs.get("iou_predictions", np.ones((1, low.shape[1]))), np.float32)
        ious = ious.reshape(-1)
        k = 0
        if self.cfg.mask_choice == "best_iou" and low.shape[1] > 1 and ious.size == low.shape[1]:
            k = int(np.argmax(ious))
        iou = float(ious[k]) if ious.size > k else float("nan")
        return upscale_logits(low[0, k], orig_hw, self.L), iou

    def segment(self, frame: Frame, detections: list[Detection]) -> list[Detection]:
        if not detections:
            return detections
        h, w = frame.camera.height, frame.camera.width
        emb = self.encode(frame.rgb)
        for d in detections:
            box = np.clip(d.box, 0, [w, h, w, h])
            logits, iou = self.mask_logits(emb, box, (h, w))
            d.mask = logits > self.cfg.mask_threshold
            d.extras["sam_iou"] = iou
        return detections


PLUGIN_SPECS = [
    PluginSpec(
        "sam",
        "segmenter",
        SamConfig,
        SamSegmenter,
        "box-prompted masks from a SAM / MobileSAM encoder + decoder ONNX pair (onnxruntime)",
        available=requires_modules("onnxruntime", extra="onnx"),
    ),
]
