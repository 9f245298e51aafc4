"""gsg bench render: time a renderer backend on the standard scene (gsg_core.bench.render)."""

from __future__ import annotations

import argparse
import dataclasses

from gsg_core.cli.common import add_json_arg, emit_json

HELP = "time a renderer backend (forward, forward+backward) on the standard Gaussian scene"
DESCRIPTION = """Time a renderer backend on the standard seeded scene of N isotropic Gaussians.

Reports ms forward (all outputs), ms forward+backward (gradients to every parameter and the pose),
blended Gaussian-pixel pairs, pairs per second, peak RSS and threads.

Example:
  gsg bench render --backend cpu --gaussians 20000 --width 320 --height 240 --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", default="auto", help="renderer plugin name, or auto (default)")
    p.add_argument("--gaussians", type=int, default=20000, help="number of Gaussians N")
    p.add_argument("--width", type=int, default=320, help="image width, pixels")
    p.add_argument("--height", type=int, default=240, help="image height, pixels")
    p.add_argument("--repeats", type=int, default=5, help="timed runs after one warm-up run")
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="set the backend's 'threads' option (backends that have one)",
    )
    p.add_argument("--seed", type=int, default=0, help="scene seed (the standard scene is 0)")
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.bench.render import bench_render
    from gsg_core.config import pick_renderer
    from gsg_core.errors import ConfigError
    from gsg_core.registry import default_registry

    reg = default_registry()
    name = pick_renderer(reg) if args.backend == "auto" else args.backend
    spec = reg.get("renderer", name, where="--backend")
    options = {}
    if args.threads is not None:
        if "threads" not in {f.name for f in dataclasses.fields(spec.config_cls)}:
            raise ConfigError(f"--threads: renderer '{name}' has no 'threads' option")
        options["threads"] = args.threads
    renderer = reg.create("renderer", name, spec.config_cls(**options))
    res = bench_render(renderer, args.gaussians, args.width, args.height, args.repeats, args.seed)
    if args.json:
        emit_json(res.to_dict())
        return 0
    for k, v in res.to_dict().items():
        print(f"{k:<28} {v:.3f}" if isinstance(v, float) else f"{k:<28} {v}")
    return 0
