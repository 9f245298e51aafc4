"""Importing pyrealsense2 on a machine without a system libusb-1.0.

pyrealsense2's extension links against ``libusb-1.0.so.0``. Where the system has none (a fresh
machine, a container), the copy that the ``libusb-package`` wheel ships is loaded first with
global symbols; the dynamic linker then satisfies pyrealsense2's dependency from it, by soname.
"""

from __future__ import annotations

import ctypes
from types import ModuleType


def load_pyrealsense2() -> ModuleType:
    """``import pyrealsense2``, falling back to the libusb of ``libusb-package`` when the system
    has none. Raises the original ImportError when neither works."""
    try:
        import pyrealsense2

        return pyrealsense2
    except ImportError as exc:
        if "libusb" not in str(exc):
            raise
        first = exc
    try:
        import libusb_package

        path = libusb_package.get_library_path()
        if path is None:
            raise first
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
        import pyrealsense2
    except (ImportError, OSError):
        raise first from None
    return pyrealsense2
