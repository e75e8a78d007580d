"""Devices: the interface, its registry, a mock for tests and the real Touch."""

from bilateral_il.devices.base import DEVICES, Device, MockDevice

__all__ = ["DEVICES", "Device", "MockDevice"]
