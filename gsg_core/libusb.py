"""Importing a native package that links against ``libusb-1.0.so.0`` on a machine without it.

pyrealsense2 and open3d link their extensions against the system's libusb-1.0. Where the system
has none (a fresh machine, a container), the copy that the ``libusb-package`` wheel ships is
loaded first with global symbols; the dynamic linker then satisfies the package's dependency
from it, by soname.
"""

from __future__ import annotations

import ctypes
from types import ModuleType


class LibusbMissing(ImportError):
    """The package needs libusb-1.0, the system has none and the ``libusb-package`` fallback
    failed too. ``str()`` is the package's own import error."""

    def __init__(self, first: ImportError, fallback: BaseException) -> None:
        super().__init__(str(first))
        self.first = first
        """The package's import error (naming the missing libusb)."""
        self.fallback = fallback
        """Why loading libusb-package's copy did not help."""


def import_with_libusb(name: str) -> ModuleType:
    """``import name`` (a top-level package), falling back to the libusb of ``libusb-package``
    when the import fails for want of libusb-1.0. Raises the import error unchanged when it is
    not about libusb, :class:`LibusbMissing` when the fallback does not help."""
    try:
        return __import__(name)
    except ImportError as exc:
        if "libusb" not in str(exc):
            raise
        first = exc
    try:
        import libusb_package

        path = libusb_package.get_library_path()
        if path is None:
            raise ImportError("libusb-package ships no library for this platform")
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
        return __import__(name)
    except (ImportError, OSError) as exc:
        raise LibusbMissing(first, exc) from None
