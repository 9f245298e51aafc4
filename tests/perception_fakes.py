"""Tiny models with the real signatures, built by the perception tests (no downloads).

- YOLO-World: an ONNX graph that finds the bright rectangle of its letterboxed input (centroid and
  spread of pixels above 0.5) and reports it in the export layout, plus fixed boxes whose place in
  the input is known, so decoding, NMS and the way back through the letterbox are checked.
- SAM: an encoder that average-pools the normalised, padded 1024 image into [1,256,64,64], and a
  decoder whose low-res logits are the pooled red channel inside the prompted box and -10 outside:
  the final mask must be "bright pixels inside the box", in original-image pixels.
- CLIP: a two-layer open_clip architecture from a config dict, random weights.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import torch
from torch import nn
from torch.nn import functional as F

SAM_MEAN = (123.675, 116.28, 103.53)
SAM_STD = (58.395, 57.12, 57.375)


def _export(
    module: nn.Module,
    args: tuple,
    path: Path,
    inputs: list[str],
    outputs: list[str],
    dynamic_axes: dict | None = None,
    metadata: dict[str, str] | None = None,
) -> Path:
    module.eval()
    torch.onnx.export(
        module,
        args,
        str(path),
        input_names=inputs,
        output_names=outputs,
        dynamic_axes=dynamic_axes,
        opset_version=17,
        dynamo=False,
    )
    if metadata:
        m = onnx.load(str(path))
        for k, v in metadata.items():
            p = m.metadata_props.add()
            p.key, p.value = k, v
        onnx.save(m, str(path))
    return path


# --- YOLO-World -------------------------------------------------------------------------------

FIXED_BOX = (10.0, 20.0, 50.0, 40.0)
"""x0, y0, x1, y1 in network-input pixels of the fixed class-1 candidate."""


class FakeYoloWorld(nn.Module):
    """Candidates: (0) the bright rectangle, class 0, score 0.9; (1) the same shifted by 1 px,
    class 0, score 0.6 (NMS removes it); (2) FIXED_BOX, class 1, score 0.8; (3) a box with score
    0.02 (below any sensible threshold)."""

    def __init__(self, size: int, nc: int, with_nms: bool) -> None:
        super().__init__()
        self.size, self.nc, self.with_nms = size, nc, with_nms
        self.register_buffer("xs", torch.arange(size, dtype=torch.float32) + 0.5)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        m = torch.clamp((images[:, 0] - 0.5) * 1000.0, 0.0, 1.0)  # [1,S,S]
        total = m.sum() + 1e-6
        cx = (m * self.xs[None, None, :]).sum() / total
        cy = (m * self.xs[None, :, None]).sum() / total
        w = torch.sqrt(12.0 * (m * (self.xs[None, None, :] - cx) ** 2).sum() / total + 1.0)
        h = torch.sqrt(12.0 * (m * (self.xs[None, :, None] - cy) ** 2).sum() / total + 1.0)
        fx0, fy0, fx1, fy1 = FIXED_BOX
        one = torch.ones_like(cx)
        boxes = torch.stack(
            [
                torch.stack([cx, cy, w, h]),
                torch.stack([cx + 1.0, cy + 1.0, w, h]),
                torch.stack(
                    [
                        one * (fx0 + fx1) / 2,
                        one * (fy0 + fy1) / 2,
                        one * (fx1 - fx0),
                        one * (fy1 - fy0),
                    ]
                ),
                torch.stack([one * 30.0, one * 30.0, one * 8.0, one * 8.0]),
            ]
        )  # [4 candidates, 4]
        scores = torch.zeros(4, self.nc) + 0.001
        scores[0, 0], scores[1, 0], scores[2, 1], scores[3, 0] = 0.9, 0.6, 0.8, 0.02
        if self.with_nms:  # [1,K,6]: x0,y0,x1,y1,score,class (candidate 1 already suppressed)
            keep = [0, 2, 3]
            b = boxes[keep]
            xyxy = torch.stack(
                [
                    b[:, 0] - b[:, 2] / 2,
                    b[:, 1] - b[:, 3] / 2,
                    b[:, 0] + b[:, 2] / 2,
                    b[:, 1] + b[:, 3] / 2,
                ],
                dim=1,
            )
            sc = torch.tensor([0.9, 0.8, 0.02])
            cl = torch.tensor([0.0, 1.0, 0.0])
            return torch.cat([xyxy, sc[:, None], cl[:, None]], dim=1)[None]
        return torch.cat([boxes.T, scores.T], dim=0)[None]  # [1, 4+nc, N]


def build_yolo_world(
    path: Path,
    classes: list[str],
    size: int = 128,
    with_nms: bool = False,
    names_metadata: bool = True,
) -> Path:
    meta = {"imgsz": str([size, size]), "task": "detect"}
    if names_metadata:
        meta["names"] = str(dict(enumerate(classes)))
    return _export(
        FakeYoloWorld(size, len(classes), with_nms),
        (torch.zeros(1, 3, size, size),),
        path,
        ["images"],
        ["output0"],
        metadata=meta,
    )


def build_wrong_model(path: Path) -> Path:
    """A model with the wrong signature: two inputs, one [1,8] output."""

    class Two(nn.Module):
        def forward(self, a, b):
            return a + b

    return _export(Two(), (torch.zeros(1, 8), torch.zeros(1, 8)), path, ["a", "b"], ["y"])


# --- SAM --------------------------------------------------------------------------------------


class FakeSamEncoder(nn.Module):
    """[1,3,1024,1024] normalised padded image -> [1,256,64,64] (16x16 average pool, tiled)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.avg_pool2d(x, 16).repeat(1, 86, 1, 1)[:, :256]


class FakeSamEncoderHWC(nn.Module):
    """Preprocessing inside (samexporter --use-preprocess): [h,w,3] float 0-255, long side 1024."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(SAM_MEAN))
        self.register_buffer("std", torch.tensor(SAM_STD))

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        x = ((img - self.mean) / self.std).permute(2, 0, 1)[None]
        x = F.pad(x, (0, 1024 - x.shape[3], 0, 1024 - x.shape[2]))
        return F.avg_pool2d(x, 16).repeat(1, 86, 1, 1)[:, :256]


class FakeSamDecoder(nn.Module):
    """SAM decoder signature; low-res logits = pooled red channel inside the box, -10 outside."""

    def __init__(self) -> None:
        super().__init__()
        c = (torch.arange(256, dtype=torch.float32) + 0.5) * 4.0  # low-res cell centres, 1024 frame
        self.register_buffer("c", c)

    def forward(
        self, image_embeddings, point_coords, point_labels, mask_input, has_mask_input, orig_im_size
    ):
        # the box corners are the points labelled 2 and 3
        is2 = (point_labels == 2).float()[..., None]
        is3 = (point_labels == 3).float()[..., None]
        p0 = (point_coords * is2).sum(1) / is2.sum(1).clamp(min=1)  # [1,2]
        p1 = (point_coords * is3).sum(1) / is3.sum(1).clamp(min=1)
        inx = (self.c >= p0[0, 0]) & (self.c < p1[0, 0])
        iny = (self.c >= p0[0, 1]) & (self.c < p1[0, 1])
        inside = (iny[:, None] & inx[None, :]).float()  # [256,256]
        red = F.interpolate(image_embeddings[:, :1], scale_factor=4.0, mode="nearest")[0, 0]
        unused = 0.0 * (
            mask_input.sum()
            + has_mask_input.sum()
            + orig_im_size.sum()
            + (point_labels == -1).float().sum()
        )
        low = inside * red + (1 - inside) * -10.0 + unused
        low = low[None, None]
        iou = torch.ones(1, 1) + unused
        return low, iou, low


def export_sam_decoder(
    module: torch.nn.Module,
    path: Path,
    orig_size: tuple[float, float],
    dynamic_axes: dict | None = None,
) -> Path:
    """Export ``module`` with SAM's decoder signature (the inputs and outputs of the real export)."""
    args = (
        torch.zeros(1, 256, 64, 64),
        torch.zeros(1, 3, 2),
        torch.zeros(1, 3),
        torch.zeros(1, 1, 256, 256),
        torch.zeros(1),
        torch.tensor(list(orig_size)),
    )
    names = ["image_embeddings", "point_coords", "point_labels", "mask_input", "has_mask_input",
             "orig_im_size"]  # fmt: skip
    outs = ["masks", "iou_predictions", "low_res_masks"]
    return _export(module, args, path, names, outs, dynamic_axes=dynamic_axes)


def build_sam(folder: Path, variant: str = "sam") -> tuple[Path, Path]:
    """encoder + decoder ONNX pair. variant 'sam': encoder input 'image' [1,3,1024,1024];
    'mobile_sam_hwc': encoder input 'input_image' [h,w,3] with the preprocessing inside."""
    folder.mkdir(parents=True, exist_ok=True)
    enc = folder / f"{variant}_encoder.onnx"
    if variant == "sam":
        _export(
            FakeSamEncoder(), (torch.zeros(1, 3, 1024, 1024),), enc, ["image"], ["image_embeddings"]
        )
    elif variant == "mobile_sam_hwc":
        _export(
            FakeSamEncoderHWC(),
            (torch.zeros(768, 1024, 3),),
            enc,
            ["input_image"],
            ["image_embeddings"],
            dynamic_axes={"input_image": {0: "h", 1: "w"}},
        )
    else:
        raise ValueError(variant)
    dec = folder / f"{variant}_decoder.onnx"
    export_sam_decoder(
        FakeSamDecoder(),
        dec,
        orig_size=(480.0, 640.0),
        dynamic_axes={"point_coords": {1: "num_points"}, "point_labels": {1: "num_points"}},
    )
    return enc, dec


# --- CLIP -------------------------------------------------------------------------------------

TINY_CLIP = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 32, "layers": 2, "width": 32, "head_width": 16, "patch_size": 8},
    "text_cfg": {"context_length": 16, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 2},
}


def build_tiny_clip(folder: Path, name: str = "gsg-tiny-clip") -> tuple[Path, Path]:
    """Write the architecture JSON and a checkpoint of random weights; returns (config, ckpt)."""
    import open_clip

    folder.mkdir(parents=True, exist_ok=True)
    cfg_path = folder / f"{name}.json"
    cfg_path.write_text(json.dumps(TINY_CLIP))
    open_clip.add_model_config(cfg_path)
    torch.manual_seed(0)
    model = open_clip.create_model(name, pretrained=None)
    ckpt = folder / f"{name}.pt"
    torch.save(model.state_dict(), ckpt)
    return cfg_path, ckpt


def build_tiny_clip_local_dir(folder: Path, ckpt: Path) -> Path:
    """A hub-style local dir (open_clip_config.json + open_clip_pytorch_model.bin)."""
    folder.mkdir(parents=True, exist_ok=True)
    body = {
        "model_cfg": TINY_CLIP,
        "preprocess_cfg": {
            "mean": [0.48145466, 0.4578275, 0.40821073],
            "std": [0.26862954, 0.26130258, 0.27577711],
        },
    }
    (folder / "open_clip_config.json").write_text(json.dumps(body))
    (folder / "open_clip_pytorch_model.bin").write_bytes(ckpt.read_bytes())
    return folder


def synthetic_rgb(h: int = 120, w: int = 160, rect=(40, 30, 80, 60)) -> np.ndarray:
    """Dark textured image with one bright rectangle (x0, y0, x1, y1)."""
    rng = np.random.default_rng(0)
    img = (20 + rng.integers(0, 30, size=(h, w, 3))).astype(np.uint8)
    x0, y0, x1, y1 = rect
    img[y0:y1, x0:x1] = (250, 240, 230)
    return img


UNUSED_SOURCE = ["source.type=tum", "source.path=unused-by-perception-tests"]
"""--set overrides that make the source section resolve without the default synthetic source
(perception commands never build the source when given an image)."""
