"""Which Vulkan devices this machine has, asked of the Vulkan loader itself (ctypes).

``arch = "auto"`` must not pick a software Vulkan device (Mesa's llvmpipe/lavapipe, Google's
SwiftShader): on a machine whose only Vulkan device is one, Taichi's CPU backend is many times
faster. Taichi does not say which device it opened, so this asks the loader, with the three
calls that need no window or surface: vkCreateInstance, vkEnumeratePhysicalDevices,
vkGetPhysicalDeviceProperties (deviceType 4 is VK_PHYSICAL_DEVICE_TYPE_CPU) and
vkGetPhysicalDeviceFeatures (shaderFloat64: whether its shaders have 64-bit floats, device.py).
"""

import ctypes
import ctypes.util
from dataclasses import dataclass

VK_STRUCTURE_TYPE_APPLICATION_INFO = 0
VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO = 1
VK_PHYSICAL_DEVICE_TYPE_CPU = 4
SHADER_FLOAT64 = 39  # VkPhysicalDeviceFeatures.shaderFloat64: the 40th of its 55 VkBool32 members
FEATURES = 55
SOFTWARE_NAMES = ("llvmpipe", "lavapipe", "swiftshader", "softpipe")


class _ApplicationInfo(ctypes.Structure):
    _fields_ = [("sType", ctypes.c_int), ("pNext", ctypes.c_void_p), ("pApplicationName", ctypes.c_char_p),
                ("applicationVersion", ctypes.c_uint32), ("pEngineName", ctypes.c_char_p),
                ("engineVersion", ctypes.c_uint32), ("apiVersion", ctypes.c_uint32)]


class _InstanceCreateInfo(ctypes.Structure):
    _fields_ = [("sType", ctypes.c_int), ("pNext", ctypes.c_void_p), ("flags", ctypes.c_uint32),
                ("pApplicationInfo", ctypes.POINTER(_ApplicationInfo)), ("enabledLayerCount", ctypes.c_uint32),
                ("ppEnabledLayerNames", ctypes.c_void_p), ("enabledExtensionCount", ctypes.c_uint32),
                ("ppEnabledExtensionNames", ctypes.c_void_p)]


class _PhysicalDeviceProperties(ctypes.Structure):
    # VkPhysicalDeviceProperties up to deviceName; the rest (limits, sparse properties) is
    # left as room, generously sized.
    _fields_ = [("apiVersion", ctypes.c_uint32), ("driverVersion", ctypes.c_uint32), ("vendorID", ctypes.c_uint32),
                ("deviceID", ctypes.c_uint32), ("deviceType", ctypes.c_int), ("deviceName", ctypes.c_char * 256),
                ("rest", ctypes.c_ubyte * 4096)]


@dataclass(frozen=True)
class VulkanDevice:
    name: str
    device_type: int
    float64: bool = True

    @property
    def software(self) -> bool:
        return self.device_type == VK_PHYSICAL_DEVICE_TYPE_CPU or any(
            s in self.name.lower() for s in SOFTWARE_NAMES)


def vulkan_devices() -> list[VulkanDevice] | None:
    """The machine's Vulkan devices, or None when there is no Vulkan loader or instance."""
    name = ctypes.util.find_library("vulkan") or "libvulkan.so.1"
    try:
        vk = ctypes.CDLL(name)
    except OSError:
        return None
    app = _ApplicationInfo(VK_STRUCTURE_TYPE_APPLICATION_INFO, None, b"simcore", 1, b"simcore", 1, 1 << 22)
    info = _InstanceCreateInfo(VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO, None, 0, ctypes.pointer(app), 0, None,
                               0, None)
    instance = ctypes.c_void_p()
    if vk.vkCreateInstance(ctypes.byref(info), None, ctypes.byref(instance)) != 0:
        return None
    try:
        count = ctypes.c_uint32(0)
        if vk.vkEnumeratePhysicalDevices(instance, ctypes.byref(count), None) != 0:
            return None
        handles = (ctypes.c_void_p * count.value)()
        if vk.vkEnumeratePhysicalDevices(instance, ctypes.byref(count), handles) not in (0, 5):  # 5: incomplete
            return None
        devices = []
        for handle in handles[:count.value]:
            props = _PhysicalDeviceProperties()
            vk.vkGetPhysicalDeviceProperties(ctypes.c_void_p(handle), ctypes.byref(props))
            features = (ctypes.c_uint32 * FEATURES)()
            vk.vkGetPhysicalDeviceFeatures(ctypes.c_void_p(handle), features)
            devices.append(VulkanDevice(props.deviceName.decode(errors="replace"), props.deviceType,
                                        bool(features[SHADER_FLOAT64])))
        return devices
    finally:
        vk.vkDestroyInstance(instance, None)


def only_software_vulkan() -> bool:
    """Does every Vulkan device of this machine run in software (or is there none)?"""
    devices = vulkan_devices()
    return not devices or all(d.software for d in devices)


def taichi_device(devices: list[VulkanDevice]) -> VulkanDevice:
    """The device Taichi opens: its first hardware one, else its first."""
    return next((d for d in devices if not d.software), devices[0])
