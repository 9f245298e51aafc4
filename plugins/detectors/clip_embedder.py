"""The ``clip`` embedder: open_clip image features of each detection's masked crop, and text
features for classes and queries. The paper uses ViT-H-14 with laion2b_s32b_b79k (1024-d).

Where the weights come from (docs/models.md):

- ``model_name`` an open_clip architecture and ``pretrained`` a tag: open_clip's own download
  cache (needs the network once, or a filled cache);
- ``pretrained`` a path to a local checkpoint file (``.bin``, ``.pt``, ``.pth``, ``.safetensors``);
- ``model_name: local-dir:/path/to/dir``: a hub-style folder with ``open_clip_config.json`` and
  the weights (``pretrained`` is then ignored);
- ``model_config``: a JSON architecture file (open_clip's model-config format) registered with
  ``open_clip.add_model_config``; its file name without ``.json`` is the model name.

Image crop per detection (``background``): the box is widened by ``crop_margin`` x its size on
every side and clipped to the image; inside that crop the pixels outside the detection's mask are
replaced by the model's normalisation mean colour (``mean``, the colour that becomes zero after
normalisation, so the background carries no signal), by black (``black``), or kept (``keep``).
A detection without a mask, or with an empty mask, is embedded from its plain box crop. The crop
then goes through the model's own open_clip preprocessing (resize, centre crop, normalise).

Text features use ``text_template`` ("an image of {}") for every text, classes and queries alike.
All features are L2-normalised float32.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from gsg_core.errors import ConfigError, ModelError
from gsg_core.registry import PluginSpec, requires_modules
from gsg_core.types import Detection, Frame

log = logging.getLogger(__name__)

DOCS = "docs/models.md"
CHECKPOINT_SUFFIXES = (".bin", ".pt", ".pth", ".safetensors", ".ckpt")
OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)


@dataclass
class ClipConfig:
    """Options of the ``clip`` embedder."""

    model_name: str = "ViT-H-14"
    """open_clip architecture, or 'local-dir:/path' for a hub-style local folder."""
    pretrained: str = "laion2b_s32b_b79k"
    """open_clip pretrained tag, or a path to a local checkpoint file."""
    model_config: Path | None = None
    """Optional JSON architecture file to register with open_clip (name = file stem)."""
    device: str = "auto"
    """'auto' (CUDA where available), 'cpu', 'cuda', 'cuda:1', ..."""
    precision: Literal["fp32", "fp16", "bf16"] = "fp32"
    """Weights and activations precision (fp16/bf16 only make sense on a GPU)."""
    batch_size: int = 32
    """Crops per forward pass."""
    crop_margin: float = 0.1
    """The box is widened by this fraction of its width/height on every side."""
    background: Literal["mean", "black", "keep"] = "mean"
    """What replaces the pixels outside the mask inside the crop (see the module docstring)."""
    text_template: str = "an image of {}"
    """Template for every text embedded ('{}' = the text as given)."""
    cache_dir: Path | None = None
    """open_clip's download cache for pretrained tags; None = its default."""

    def __post_init__(self) -> None:
        if "{}" not in self.text_template:
            raise ValueError(f"text_template must contain '{{}}', got {self.text_template!r}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if not 0.0 <= self.crop_margin <= 2.0:
            raise ValueError(f"crop_margin must be in [0, 2], got {self.crop_margin}")


# ---------------------------------------------------------------------------------------------
# plain functions


def crop_window(
    box: np.ndarray, margin: float, width: int, height: int
) -> tuple[int, int, int, int]:
    """Integer window x0, y0, x1, y1 (exclusive) of ``box`` widened by ``margin`` x its size,
    clipped to the image and at least one pixel."""
    x0, y0, x1, y1 = (float(v) for v in box)
    mx, my = margin * max(x1 - x0, 0.0), margin * max(y1 - y0, 0.0)
    xa = int(np.clip(np.floor(x0 - mx), 0, width - 1))
    ya = int(np.clip(np.floor(y0 - my), 0, height - 1))
    xb = int(np.clip(np.ceil(x1 + mx), xa + 1, width))
    yb = int(np.clip(np.ceil(y1 + my), ya + 1, height))
    return xa, ya, xb, yb


def masked_crop(
    rgb: np.ndarray,
    box: np.ndarray,
    mask: np.ndarray | None,
    margin: float,
    background: str,
    fill: tuple[int, int, int],
) -> np.ndarray:
    """[h,w,3] uint8 crop of ``rgb`` around ``box`` with outside-mask pixels set to ``fill``
    (``background`` 'mean' or 'black'; 'keep' leaves them). See the module docstring."""
    h, w = rgb.shape[:2]
    xa, ya, xb, yb = crop_window(box, margin, w, h)
    crop = rgb[ya:yb, xa:xb].copy()
    if mask is not None and background != "keep":
        m = mask[ya:yb, xa:xb]
        if m.any():
            crop[~m] = fill
    return crop


def _looks_like_path(s: str) -> bool:
    return os.sep in s or s.startswith(".") or s.lower().endswith(CHECKPOINT_SUFFIXES)


# ---------------------------------------------------------------------------------------------
# the plugin


class ClipEmbedder:
    """open_clip image and text features (see the module docstring)."""

    def __init__(self, cfg: ClipConfig) -> None:
        import open_clip
        import torch

        self.cfg = cfg
        self.torch = torch
        name = cfg.model_name
        if cfg.model_config is not None:
            p = Path(cfg.model_config)
            if not p.is_file() or p.suffix != ".json":
                raise ModelError(
                    f"clip: model_config {p} is not a JSON file (open_clip's model-config format: "
                    f"embed_dim, vision_cfg, text_cfg); see {DOCS}"
                )
            open_clip.add_model_config(p)
        pretrained: str | None = cfg.pretrained or None
        if name.startswith("local-dir:"):
            folder = Path(name[len("local-dir:") :])
            if not (folder / "open_clip_config.json").is_file():
                raise ModelError(
                    f"clip: {folder} is not an open_clip model folder: it needs "
                    f"open_clip_config.json (with model_cfg) and the weights "
                    f"(open_clip_pytorch_model.bin or .safetensors); see {DOCS}"
                )
            weights = [f for f in folder.iterdir() if f.suffix in CHECKPOINT_SUFFIXES]
            if not weights:
                raise ModelError(
                    f"clip: {folder} has open_clip_config.json but no weights file "
                    f"({', '.join(CHECKPOINT_SUFFIXES)}); open_clip would start from random "
                    f"weights. See {DOCS}"
                )
            pretrained = None
        else:
            if name.replace("/", "-") not in open_clip.list_models():
                raise ModelError(
                    f"clip: unknown open_clip architecture '{name}'; give an architecture from "
                    f"open_clip.list_models(), a model_config JSON, or local-dir:/path; see {DOCS}"
                )
            if pretrained is None:
                raise ConfigError(
                    "embedder.pretrained is empty: random CLIP weights would give meaningless "
                    "features; give a tag or a checkpoint path"
                )
            if _looks_like_path(pretrained) and not Path(pretrained).is_file():
                raise ModelError(
                    f"clip: checkpoint file not found: {pretrained} (embedder.pretrained). "
                    f"Expected an open_clip state dict for '{name}'; see {DOCS}"
                )
        device = cfg.device
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        try:
            model, _, preprocess = open_clip.create_model_and_transforms(
                name,
                pretrained=pretrained,
                device=self.device,
                precision=cfg.precision,
                cache_dir=str(cfg.cache_dir) if cfg.cache_dir else None,
            )
            self.tokenizer = open_clip.get_tokenizer(name)
        except (RuntimeError, OSError, ValueError, KeyError) as exc:
            where = pretrained or name
            raise ModelError(
                f"clip: cannot load '{name}' weights from {where}: {type(exc).__name__}: {exc}. "
                f"Without network, download the weights once elsewhere and set "
                f"embedder.pretrained=/path/to/open_clip_pytorch_model.bin or "
                f"embedder.model_name=local-dir:/path; see {DOCS}"
            ) from exc
        model.eval()
        self.model = model
        self.preprocess = preprocess
        mean = getattr(model.visual, "image_mean", None) or OPENAI_MEAN
        self.fill = tuple(int(round(255 * float(m))) for m in mean[:3])
        self.dim = int(self._encode_text([""]).shape[1])
        log.info(
            "clip: %s (%s) on %s, %d-d", name, pretrained or "local dir", self.device, self.dim
        )

    def _encode_text(self, texts: list[str]) -> np.ndarray:
        torch = self.torch
        with torch.no_grad():
            tokens = self.tokenizer(texts).to(self.device)
            f = self.model.encode_text(tokens).float()
            f = torch.nn.functional.normalize(f, dim=-1)
        return f.cpu().numpy().astype(np.float32)

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        if isinstance(texts, str):
            raise ConfigError("embed_text takes a list of texts, got one string")
        if not texts:
            return np.zeros((0, self.dim), dtype=np.float32)
        prompts = [self.cfg.text_template.format(t) for t in texts]
        out = [self._encode_text(prompts[i : i + 256]) for i in range(0, len(prompts), 256)]
        return np.concatenate(out, axis=0)

    def embed_crops(self, crops: list[np.ndarray]) -> np.ndarray:
        """[h,w,3] uint8 crops -> [K, dim] float32 normalised image features."""
        from PIL import Image

        torch = self.torch
        feats = []
        dtype = next(self.model.parameters()).dtype
        for i in range(0, len(crops), self.cfg.batch_size):
            batch = torch.stack(
                [self.preprocess(Image.fromarray(c)) for c in crops[i : i + self.cfg.batch_size]]
            )
            with torch.no_grad():
                f = self.model.encode_image(batch.to(self.device, dtype=dtype)).float()
                feats.append(torch.nn.functional.normalize(f, dim=-1).cpu().numpy())
        if not feats:
            return np.zeros((0, self.dim), dtype=np.float32)
        return np.concatenate(feats, axis=0).astype(np.float32)

    def embed_detections(self, frame: Frame, detections: list[Detection]) -> list[Detection]:
        crops = [
            masked_crop(
                frame.rgb,
                d.box,
                d.mask,
                self.cfg.crop_margin,
                self.cfg.background,
                (0, 0, 0) if self.cfg.background == "black" else self.fill,
            )
            for d in detections
        ]
        feats = self.embed_crops(crops)
        for d, f in zip(detections, feats, strict=True):
            d.feature = f
        return detections


def _factory(cfg: ClipConfig) -> Any:
    return ClipEmbedder(cfg)


PLUGIN_SPECS = [
    PluginSpec(
        "clip",
        "embedder",
        ClipConfig,
        _factory,
        "open_clip image features of masked crops and text features (paper: ViT-H-14)",
        available=requires_modules("open_clip", "PIL", extra="clip"),
    ),
]
