"""Serial ports on this machine, and the USB adapter's latency timer of a port."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

from serial.tools import list_ports

SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")


@dataclass(frozen=True)
class PortInfo:
    device: str
    description: str
    manufacturer: str
    product: str
    serial_number: str
    vid_pid: str  # "0403:6014" for a USB device, "" otherwise
    latency_timer_ms: int | None

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def list_serial_ports() -> list[PortInfo]:
    ports = []
    for p in sorted(list_ports.comports(), key=lambda p: p.device):
        vid_pid = f"{p.vid:04x}:{p.pid:04x}" if p.vid is not None and p.pid is not None else ""
        ports.append(PortInfo(
            device=p.device,
            description=p.description if p.description and p.description != "n/a" else "",
            manufacturer=p.manufacturer or "",
            product=p.product or "",
            serial_number=p.serial_number or "",
            vid_pid=vid_pid,
            latency_timer_ms=usb_latency_timer_ms(p.device),
        ))
    return ports


def usb_latency_timer_ms(port: str, sysfs: Path = SYSFS_USB_SERIAL) -> int | None:
    """The ftdi_sio latency timer of `port` (symlinks such as /dev/serial/by-id/... are followed).

    None when the port is not a USB-serial adapter that has one (ACM devices, ptys, other OSes).
    """
    name = os.path.basename(os.path.realpath(port))
    try:
        return int((sysfs / name / "latency_timer").read_text().strip())
    except (OSError, ValueError):
        return None
