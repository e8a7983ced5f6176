"""Finding the servo controller: probe serial ports with PING + GET_INFO (``robot find-port``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from serial.tools import list_ports

from robot.motors.servo_controller import ServoController
from robot.motors.transport import LinkError, SerialConfig, SerialLink


def find_ports(link: SerialConfig, n_racks: int, candidates: list[str] | None = None,
               report: Callable[[str], None] = lambda line: print(line, flush=True)) -> list[str]:
    """Serial ports whose device answers PING and GET_INFO with ``n_racks`` racks.

    ``candidates`` default to every port pyserial lists; each probe is short (one retry, no
    reconnect), and ``report`` gets one line per port saying what answered there.
    """
    if candidates is None:
        candidates = [p.device for p in list_ports.comports()]
    found = []
    for dev in candidates:
        probe = SerialLink(dataclasses.replace(link, port=dev, retries=1, reconnect_timeout_s=0.0, timeout_s=0.1))
        try:
            probe.open()
            ctrl = ServoController(probe, n_racks)
            ctrl.ping()
            info = ctrl.info()
            report(f"  {dev}: {info.name} v{info.version}, {info.n_racks} racks")
            if info.n_racks == n_racks:
                found.append(dev)
        except (LinkError, OSError, ValueError) as e:
            report(f"  {dev}: no controller ({type(e).__name__}: {e})")
        except Exception as e:  # noqa: BLE001  (pyserial raises many kinds on odd ports)
            report(f"  {dev}: not usable ({type(e).__name__}: {e})")
        finally:
            probe.close()
    return found
