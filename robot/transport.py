"""Transports from the velocity interface to the X3's board: its serial link, or memory for tests.

:class:`SerialTransport` writes :func:`~robot.x3.motion_frame` bytes over pyserial (115200 baud, the
board's ``/dev/myserial`` by default) and decodes the board's reports. A port that vanishes (cable out,
board reset) raises :class:`TransportError` with the port's name once reconnection has failed, after an
attempt to send a stop frame; :meth:`SerialTransport.send` retries the connection ``reconnect_tries``
times first.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from .x3 import STOP_FRAME, ReportDecoder, motion_frame

log = logging.getLogger(__name__)


class TransportError(RuntimeError):
    """The link to the base failed; the message names the port."""


@dataclass
class MemoryTransport:
    """Keeps every frame sent (tests, dry runs)."""

    frames: list[bytes] = field(default_factory=list)

    def send(self, vx: float, vy: float, wz: float) -> None:
        self.frames.append(motion_frame(vx, vy, wz))

    def stop(self) -> None:
        self.frames.append(STOP_FRAME)

    def close(self) -> None:
        pass


class SerialTransport:
    """The board's serial protocol over pyserial."""

    def __init__(
        self,
        port: str = "/dev/myserial",
        baudrate: int = 115200,
        timeout: float = 0.05,
        reconnect_tries: int = 3,
        reconnect_wait: float = 0.2,
        car_type: int = 1,
    ):
        try:
            import serial
        except ImportError:
            from common import require

            require("robot", "the X3 serial transport")
            raise
        self._serial_module = serial
        self.port, self.baudrate, self.timeout = port, baudrate, timeout
        self.reconnect_tries, self.reconnect_wait, self.car_type = reconnect_tries, reconnect_wait, car_type
        self.decoder = ReportDecoder()
        self._link = None
        self._open()

    def _open(self) -> None:
        try:
            self._link = self._serial_module.Serial(
                self.port, self.baudrate, timeout=self.timeout, write_timeout=self.timeout
            )
        except (self._serial_module.SerialException, OSError) as err:
            self._link = None
            raise TransportError(f"cannot open serial port {self.port!r}: {err}") from None

    def _write(self, frame: bytes) -> None:
        for attempt in range(self.reconnect_tries + 1):
            try:
                if self._link is None:
                    self._open()
                self._link.write(frame)
                return
            except (self._serial_module.SerialException, OSError, TransportError) as err:
                log.warning(
                    "serial port %s failed (%s); reconnect %d of %d", self.port, err, attempt + 1, self.reconnect_tries
                )
                self._close_quietly()
                time.sleep(self.reconnect_wait)
        raise TransportError(f"serial port {self.port!r} is gone (tried {self.reconnect_tries} reconnects)")

    def send(self, vx: float, vy: float, wz: float) -> None:
        """One motion command (body frame, m/s and rad/s)."""
        try:
            self._write(motion_frame(vx, vy, wz, self.car_type))
        except TransportError:
            self.stop()
            raise

    def stop(self) -> None:
        """Best effort: a zero-velocity frame, even on a link that has just failed."""
        try:
            if self._link is None:
                self._open()
            self._link.write(STOP_FRAME)
        except (self._serial_module.SerialException, OSError, TransportError) as err:
            log.error("could not send the stop frame on %s: %s", self.port, err)

    def read_reports(self):
        """Reports decoded from whatever the board has sent since the last call."""
        if self._link is None:
            return []
        try:
            waiting = self._link.in_waiting
            return self.decoder.feed(self._link.read(waiting)) if waiting else []
        except (self._serial_module.SerialException, OSError) as err:
            raise TransportError(f"reading serial port {self.port!r} failed: {err}") from None

    def _close_quietly(self) -> None:
        try:
            if self._link is not None:
                self._link.close()
        except (self._serial_module.SerialException, OSError):
            pass  # closing a dead port may fail; it is gone either way
        self._link = None

    def close(self) -> None:
        self.stop()
        self._close_quietly()
