"""Device plug-ins of the sim node: the protocol and the name -> ``module:Class`` registry.

The sim node steps physics at ``physics_rate`` (sim time) and, after each step, calls every
device's ``step(t, body)``; a device publishes whatever falls due at sim time ``t`` [s] (stamps
are sim time: ``mobi_sim.clock.stamp(t)``). Devices create their own publishers, subscriptions
and parameters on the node they are given.

Adding a device: write ``class MyDevice`` with the constructor and ``step`` below in any module,
then either list ``"my_module:MyDevice"`` directly in the node's ``devices`` parameter or call
``register("name", "my_module:MyDevice")`` (the node never needs editing). A name that cannot be
resolved (unknown, module missing, class missing, constructor raising) is reported with the reason
and the node runs on without it. A device may define ``close()``, called when the node is destroyed,
and ``flush()``: the node then sets the device's ``batch`` attribute to True and calls ``flush()``
after every burst of physics steps (at rate 0, ``steps_per_spin`` steps), so the device may queue
what falls due in ``step`` and compute it in one go (each item still at its own step's pose and
stamp); a device used outside the node (``batch`` False) must do its work in ``step``.
"""
from __future__ import annotations

import importlib
import zlib
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from rclpy.node import Node

    from .omni_body import OmniBody
    from .world import World

__all__ = ["Device", "DeviceError", "REGISTRY", "register", "resolve", "device_rng", "build_devices"]


@runtime_checkable
class Device(Protocol):
    """A simulated sensor or actuator attached to the sim node."""

    def __init__(self, node: "Node", world: "World", robot: dict, rng: np.random.Generator) -> None: ...

    def step(self, t: float, body: "OmniBody") -> None:
        """Called after every physics step; ``t`` = sim time [s] at the end of the step."""
        ...


class DeviceError(RuntimeError):
    """A device that cannot be resolved or built; the message says which and why."""


#: name -> "module:Class"
REGISTRY: dict[str, str] = {
    "sonar": "mobi_sim.sonar_device:SonarDevice",
    "bumpers": "mobi_sim.bumper_device:BumperDevice",
    "cameras": "mobi_sim.camera_device:CameraDevice",
}

#: entries of the ``devices`` list that stand for "nothing" (ROS list parameters cannot be empty)
PLACEHOLDERS = ("", "none")


def register(name: str, target: str) -> None:
    """Register (or replace) ``name`` -> ``"module:Class"``."""
    if ":" not in target:
        raise DeviceError(f"device {name!r}: target {target!r} is not 'module:Class'")
    REGISTRY[name] = target


def resolve(name: str) -> Any:
    """The class for a registered name or a literal ``module:Class``; DeviceError saying why not."""
    target = REGISTRY.get(name, name if ":" in name else None)
    if target is None:
        raise DeviceError(f"device {name!r}: unknown (registered: {', '.join(sorted(REGISTRY))}; "
                          f"or give 'module:Class')")
    mod_name, _, cls_name = target.partition(":")
    try:
        mod = importlib.import_module(mod_name)
    except ModuleNotFoundError as e:
        raise DeviceError(f"device {name!r}: module {mod_name!r} not found ({e})") from None
    except Exception as e:  # noqa: BLE001 - a broken plug-in must not take the node down
        raise DeviceError(f"device {name!r}: importing {mod_name!r} failed: {type(e).__name__}: {e}") from None
    cls = getattr(mod, cls_name, None)
    if cls is None:
        raise DeviceError(f"device {name!r}: module {mod_name!r} has no {cls_name!r}")
    if not callable(getattr(cls, "step", None)):
        raise DeviceError(f"device {name!r}: {target} has no step(t, body) method")
    return cls


def device_rng(seed: int, name: str) -> np.random.Generator:
    """Each device's own generator: the run's seed and a stable hash of the device name, so adding
    or removing one device never changes another's random stream."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(zlib.crc32(name.encode()),)))


def build_devices(names, node, world, robot: dict, seed: int) -> tuple[list, list]:
    """Construct the listed devices. Returns ``([(name, device)], [error message])``."""
    devices, errors = [], []
    seen = set()
    for name in names:
        name = str(name).strip()
        if name.lower() in PLACEHOLDERS:
            continue
        if name in seen:
            errors.append(f"device {name!r}: listed twice (ignored the second)")
            continue
        seen.add(name)
        try:
            cls = resolve(name)
        except DeviceError as e:
            errors.append(str(e))
            continue
        try:
            devices.append((name, cls(node, world, robot, device_rng(seed, name))))
        except Exception as e:  # noqa: BLE001 - report, keep the node running without it
            errors.append(f"device {name!r}: constructor failed: {type(e).__name__}: {e}")
    return devices, errors
