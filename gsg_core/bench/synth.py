"""Synthetic-scene benchmark: how fast the built-in generator renders frames.

The issue's target: 120 frames at 320x240 of preset medium in under 30 s on 2 cores.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

from gsg_core.io.synth import make_source
from gsg_core.registry import Registry, default_registry

TARGET_SECONDS = 30.0


@dataclass
class SynthBench:
    preset: str
    frames: int
    width: int
    height: int
    setup_s: float
    """Building the scene and the trajectory."""
    seconds: float
    """Wall-clock seconds to render every frame."""
    cpu_seconds: float
    """Process CPU seconds for the same (the machine's load does not count here)."""
    frames_per_s: float
    target_s: float
    meets_target: bool
    ground_truth_s: float | None = None
    """Seconds for the ground truth (objects and semantic points), when measured."""

    def to_dict(self) -> dict:
        return asdict(self)


def bench_synth(
    frames: int = 120,
    width: int = 320,
    height: int = 240,
    preset: str = "medium",
    seed: int = 0,
    ground_truth: bool = False,
    registry: Registry | None = None,
) -> SynthBench:
    registry = registry or default_registry()  # plugin loading is not the generator's time
    t0 = time.perf_counter()
    src = make_source(
        {"preset": preset, "seed": seed, "frames": frames, "width": width, "height": height},
        registry,
    )
    t1, c1 = time.perf_counter(), time.process_time()
    n = sum(1 for _ in src)
    t2, c2 = time.perf_counter(), time.process_time()
    gt_s = None
    if ground_truth:
        src.ground_truth()
        gt_s = time.perf_counter() - t2
    secs = t2 - t1
    scaled_target = TARGET_SECONDS * frames * width * height / (120 * 320 * 240)
    return SynthBench(
        preset,
        n,
        width,
        height,
        t1 - t0,
        secs,
        c2 - c1,
        n / secs if secs > 0 else float("inf"),
        scaled_target,
        secs < scaled_target,
        gt_s,
    )
