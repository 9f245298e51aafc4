"""Opening ONNX models with onnxruntime, with errors that name the file and its expected signature.

Used by the ONNX-based perception plugins; onnxruntime is imported only when a model is opened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gsg_core.errors import ModelError


def open_onnx_session(
    path: Path, providers: list[str], threads: int, *, missing: str, unloadable: str
) -> Any:
    """An ``onnxruntime.InferenceSession`` for ``path``.

    providers: onnxruntime providers (empty: CUDA when available, then CPU); threads: intra-op
    threads (0: onnxruntime's default). ``missing`` is the ModelError text for a file that does
    not exist; ``unloadable`` the text for a file it cannot load, where ``{error}`` stands for
    onnxruntime's own error.
    """
    import onnxruntime as ort

    if not path.is_file():
        raise ModelError(missing)
    opts = ort.SessionOptions()
    if threads > 0:
        opts.intra_op_num_threads = threads
    avail = ort.get_available_providers()
    chosen = providers or [
        p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in avail
    ]
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=chosen)
    except Exception as exc:  # onnxruntime raises its own exception types for bad files
        raise ModelError(unloadable.replace("{error}", f"{type(exc).__name__}: {exc}")) from exc
