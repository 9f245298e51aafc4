"""Importing pyrealsense2 on a machine without a system libusb-1.0 (gsg_core.libusb)."""

from __future__ import annotations

from types import ModuleType

from gsg_core.libusb import import_with_libusb


def load_pyrealsense2() -> ModuleType:
    """``import pyrealsense2``, falling back to the libusb of ``libusb-package`` when the system
    has none. Raises an ImportError with pyrealsense2's own message when neither works."""
    return import_with_libusb("pyrealsense2")
