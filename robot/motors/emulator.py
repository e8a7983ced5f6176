"""An emulator of the servo controller's firmware on a pseudo-terminal, backed by the twin.

:class:`FirmwareEmulator` opens a pty pair (``os.openpty``, the slave in raw mode: real tty
semantics, so pyserial on the host cannot tell it from a USB serial adapter) and publishes
the slave under a stable symlink, the way ``/dev/serial/by-id/...`` names a real adapter.
A thread decodes the host's frames (:mod:`robot.motors.protocol`, the same codec as the
host), answers them, and steps a :class:`ServoBackend` at ``physics_hz`` on the shared
clock: :class:`PlantServos` wraps the twin's plant, :class:`IdealServos` is a plain servo
model for protocol tests. Behaviour the host relies on:

- watchdog: after the first SET_TARGETS, if no SET_TARGETS arrives for ``watchdog_ms``
  (device time) the servos hold their current position and status says WATCHDOG_HOLD, up to and
  including the reply to the SET_TARGETS that ends the hold (so the host always learns of it);
- e-stop (command or :meth:`FirmwareEmulator.press_estop`): hold, refuse SET_TARGETS;
- limits: targets clamped to SET_LIMITS, then to the rack's physical travel;
- duplicates: a frame with the sequence number and command of the last one is answered
  from the reply cache without executing it again.

Fault injection (:class:`FaultConfig`, changeable at run time): incoming frames dropped or
corrupted, replies dropped, corrupted, delayed, or preceded by garbage, and
:meth:`FirmwareEmulator.disconnect` which pulls the "cable" (the pty disappears and comes
back under the same path).
"""

from __future__ import annotations

import abc
import dataclasses
import heapq
import os
import select
import shutil
import struct
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from robot.clock import Clock, LoopThread, MonotonicClock
from robot.config import require
from robot.motors import protocol as P

# --------------------------------------------------------------------------- servo backends


class ServoBackend(abc.ABC):
    """What the firmware drives: 2N rack servos (mm), optionally with a body that has node poses."""

    n_racks: int

    @abc.abstractmethod
    def reset(self, q_mm: np.ndarray) -> None:
        """Put every rack at ``q_mm`` (power-up pose)."""

    @abc.abstractmethod
    def step(self, q_target_mm: np.ndarray, dt_s: float) -> None:
        """Advance by ``dt_s`` with the servos commanded to ``q_target_mm``."""

    @property
    @abc.abstractmethod
    def q_actual(self) -> np.ndarray:
        """Rack positions the servo encoders read (mm)."""

    def node_poses(self) -> np.ndarray | None:
        """(N+1, 3) true node poses of the body, if there is one (for the simulated camera)."""
        return None

    def pop_events(self) -> list[Any]:
        """Body events since the last call (the twin's jam/snap events)."""
        return []

    def metadata(self) -> dict[str, Any]:
        return {}


class IdealServos(ServoBackend):
    """Servos that follow their target with a first-order lag and a rate limit (no body)."""

    def __init__(self, n_racks: int, tau_s: float = 0.02, rate_mm_s: float = 200.0) -> None:
        self.n_racks, self.tau_s, self.rate_mm_s = n_racks, tau_s, rate_mm_s
        self._q = np.zeros(n_racks)

    def reset(self, q_mm: np.ndarray) -> None:
        self._q = np.asarray(q_mm, dtype=np.float64).copy()

    def step(self, q_target_mm: np.ndarray, dt_s: float) -> None:
        a = 1.0 - np.exp(-dt_s / self.tau_s) if self.tau_s > 0 else 1.0
        dq = np.clip(a * (np.asarray(q_target_mm) - self._q), -self.rate_mm_s * dt_s, self.rate_mm_s * dt_s)
        self._q = self._q + dq

    @property
    def q_actual(self) -> np.ndarray:
        return self._q.copy()


class PlantServos(ServoBackend):
    """The twin's plant (:class:`robot.sim.plant.Plant`) as the firmware's servos and body."""

    def __init__(self, plant: Any, n_racks: int) -> None:
        self.plant, self.n_racks = plant, n_racks

    def reset(self, q_mm: np.ndarray) -> None:
        self.plant.reset(np.asarray(q_mm, dtype=np.float64))

    def step(self, q_target_mm: np.ndarray, dt_s: float) -> None:
        self.plant.step(np.asarray(q_target_mm, dtype=np.float64), dt_s)

    @property
    def q_actual(self) -> np.ndarray:
        return np.asarray(self.plant.q_actual, dtype=np.float64).copy()

    def node_poses(self) -> np.ndarray | None:
        return np.asarray(self.plant.node_poses(), dtype=np.float64)

    def pop_events(self) -> list[Any]:
        return list(self.plant.pop_events())


# --------------------------------------------------------------------------- config


@dataclasses.dataclass(frozen=True)
class FaultConfig:
    """Fault injection; probabilities are per frame, delays in wall seconds."""

    drop_rx: float  # host frame lost before the firmware sees it
    corrupt_rx: float  # one byte of a host frame flipped (the firmware NACKs BAD_CRC)
    drop_tx: float  # reply lost
    corrupt_tx: float  # one byte of a reply flipped
    late_prob: float  # reply held back by late_s
    late_s: float
    garbage_prob: float  # random bytes written before a reply
    garbage_max: int

    def validate(self, name: str = "bench.emulator.firmware.faults") -> None:
        for k in ("drop_rx", "corrupt_rx", "drop_tx", "corrupt_tx", "late_prob", "garbage_prob"):
            v = getattr(self, k)
            require(0.0 <= v <= 1.0, f"{name}.{k}", "a probability in [0, 1]", v)
        require(self.late_s >= 0, f"{name}.late_s", "wall seconds, >= 0", self.late_s)
        require(self.garbage_max >= 1, f"{name}.garbage_max", "bytes, >= 1", self.garbage_max)


@dataclasses.dataclass(frozen=True)
class FirmwareConfig:
    """The emulated controller (params ``bench.emulator.firmware``)."""

    counts_per_mm: float  # true drive-train scale (params: the host's nominal value)
    offset_spread_counts: int  # true homing offsets drawn in ±spread (the host must calibrate)
    travel_min_mm: float  # physical rack travel (beyond the controller's bounds)
    travel_max_mm: float
    power_up_mm: float  # pose at power-up: the calibration reference pose
    watchdog_ms: int  # power-up watchdog period until the host sets one
    physics_hz: float  # backend steps per second of device time
    name: str
    faults: FaultConfig

    def validate(self, name: str = "bench.emulator.firmware") -> None:
        require(self.counts_per_mm > 0, f"{name}.counts_per_mm", "must be > 0", self.counts_per_mm)
        require(self.physics_hz > 0, f"{name}.physics_hz", "must be > 0", self.physics_hz)
        require(self.offset_spread_counts >= 0, f"{name}.offset_spread_counts", "must be >= 0",
                self.offset_spread_counts)
        require(self.travel_min_mm < self.travel_max_mm, f"{name}.travel_min_mm",
                f"must be below travel_max_mm ({self.travel_max_mm})", self.travel_min_mm)
        require(self.travel_min_mm <= self.power_up_mm <= self.travel_max_mm, f"{name}.power_up_mm",
                f"inside the travel [{self.travel_min_mm}, {self.travel_max_mm}] mm", self.power_up_mm)
        require(self.watchdog_ms >= P.MIN_WATCHDOG_MS, f"{name}.watchdog_ms", f"at least {P.MIN_WATCHDOG_MS}",
                self.watchdog_ms)


@dataclasses.dataclass
class FirmwareStats:
    frames_rx: int = 0
    bad_crc_rx: int = 0
    dropped_rx: int = 0
    replies: int = 0
    nacks: int = 0
    duplicates: int = 0
    dropped_tx: int = 0
    set_targets: int = 0
    watchdog_trips: int = 0
    disconnects: int = 0
    resets: int = 0
    overruns: int = 0  # physics ticks skipped because the host machine fell behind


TickHook = Callable[[int, "FirmwareEmulator"], None]
LINK_DIR_PREFIX = "robot-emu-"  # + pid + "-": the folder of the pty's stable symlink, one per emulator


def remove_stale_link_dirs() -> list[Path]:
    """Remove the symlink folders of emulators whose process is gone (a recorder killed with SIGKILL
    cannot clean up after itself): ``<tmp>/robot-emu-<pid>-*`` of this user whose pid is not running."""
    removed = []
    for d in Path(tempfile.gettempdir()).glob(f"{LINK_DIR_PREFIX}*-*"):
        pid = d.name[len(LINK_DIR_PREFIX):].split("-", 1)[0]
        if not pid.isdigit() or not d.is_dir() or d.is_symlink() or d.stat().st_uid != os.getuid():
            continue
        try:
            os.kill(int(pid), 0)
            continue  # still running (or another user's process with that pid): not ours to remove
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


# --------------------------------------------------------------------------- emulator


class FirmwareEmulator:
    """The controller firmware on a pty; use as a context manager, connect pyserial to :attr:`port`."""

    IDLE_RESYNC_S = 0.002  # line idle this long with a partial frame buffered: drop it (resync)

    def __init__(
        self,
        n_racks: int,
        servos: ServoBackend,
        cfg: FirmwareConfig,
        clock: Clock | None = None,
        seed: int = 0,
        link_dir: str | Path | None = None,
    ) -> None:
        self.n_racks = n_racks
        self.cfg = cfg
        self.servos = servos
        self.clock = clock or MonotonicClock()
        self.faults = self.cfg.faults
        self.stats = FirmwareStats()
        self._rng = np.random.default_rng(seed)
        spread = self.cfg.offset_spread_counts
        self.true_offsets = self._rng.integers(-spread, spread + 1, n_racks).astype(np.float64)
        self.true_scale = np.full(n_racks, float(self.cfg.counts_per_mm))
        if link_dir is None:
            remove_stale_link_dirs()
        self._tmp = None if link_dir else tempfile.TemporaryDirectory(prefix=f"{LINK_DIR_PREFIX}{os.getpid()}-")
        self._dir = Path(link_dir or self._tmp.name)  # type: ignore[union-attr]
        self.port = str(self._dir / "ttyROBOT0")
        self._lock = threading.RLock()
        self._master: int | None = None
        self._slave: int | None = None
        self._parser = P.FrameParser()
        self._late: list[tuple[float, int, bytes]] = []  # (wall due, tiebreak, bytes)
        self._late_n = 0
        self._worker = LoopThread(self._run, "firmware-emulator")
        self._hooks: list[TickHook] = []
        self._last_rx = 0.0
        self.events: list[Any] = []  # backend (plant) events, for the sim bench and tests
        # firmware state
        self.watchdog_ms = self.cfg.watchdog_ms
        self.estopped = False
        self.booted = True
        self.limits_lo = np.full(n_racks, -(2**31), dtype=np.float64)
        self.limits_hi = np.full(n_racks, 2**31 - 1, dtype=np.float64)
        self.limited = False
        self.fault = False
        self.holding = False
        self._armed = False
        self._last_cmd_ns = 0
        self._last = (-1, -1, b"", b"")  # seq, cmd, payload, reply
        self.command_log: list[tuple[int, int]] = []  # (device t_ns, seq) of executed SET_TARGETS
        q0 = np.full(n_racks, self.cfg.power_up_mm)
        self.servos.reset(q0)
        self.target_mm = q0.copy()
        self._dt_ns = int(round(1e9 / self.cfg.physics_hz))
        self._next_tick = 0
        self._t0_ns = self.clock.now_ns()

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> FirmwareEmulator:
        self._open_pty()
        self._next_tick = self.clock.now_ns() + self._dt_ns
        self._worker.start()
        return self

    def stop(self) -> None:
        self._worker.stop()
        self._close_pty()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> FirmwareEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def add_tick_hook(self, hook: TickHook) -> None:
        """Call ``hook(t_ns, emulator)`` after every physics step (the simulated camera samples here)."""
        self._hooks.append(hook)

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp_link = self._dir / f".link{os.getpid()}"
        tmp_link.unlink(missing_ok=True)
        os.symlink(os.ttyname(slave), tmp_link)
        os.replace(tmp_link, self.port)
        with self._lock:
            self._master, self._slave = master, slave
            self._parser.reset()

    def _close_pty(self) -> None:
        with self._lock:
            for fd in (self._master, self._slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = None
        Path(self.port).unlink(missing_ok=True)

    def disconnect(self, down_s: float, block: bool = False) -> None:
        """Pull the cable: the pty vanishes for ``down_s`` wall seconds, then comes back at :attr:`port`.

        The servos keep running on their watchdog meanwhile (they hold once it trips).
        """
        self.stats.disconnects += 1
        self._close_pty()

        def back() -> None:
            time.sleep(down_s)
            if self._worker.running:
                self._open_pty()

        if block:
            back()
        else:
            threading.Thread(target=back, daemon=True).start()

    def press_estop(self) -> None:
        """The controller's own e-stop button."""
        with self._lock:
            self._latch_estop()

    def power_cycle(self) -> None:
        """A controller reset (brown-out, watchdog reboot): the firmware forgets the host's setup.

        Default watchdog, no limits, e-stop and reply cache cleared, not armed, ``BOOTED`` set
        until the next SET_WATCHDOG; the servos hold where they are (absolute encoders keep
        their counts, so a correct calibration still holds).
        """
        with self._lock:
            self.stats.resets += 1
            self.watchdog_ms = self.cfg.watchdog_ms
            self.booted = True
            self.estopped = self.holding = self.limited = False
            self._armed = False
            self.limits_lo = np.full(self.n_racks, -(2**31), dtype=np.float64)
            self.limits_hi = np.full(self.n_racks, 2**31 - 1, dtype=np.float64)
            self._last = (-1, -1, b"", b"")
            self.target_mm = self.servos.q_actual
            self._parser.reset()

    def set_faults(self, faults: FaultConfig) -> None:
        self.faults = faults

    # ---------------------------------------------------------------- state

    def device_time_ms(self) -> int:
        return int((self.clock.now_ns() - self._t0_ns) // 1_000_000)

    def positions_counts(self) -> np.ndarray:
        return np.rint(self.true_offsets + self.true_scale * self.servos.q_actual).astype(np.int64)

    def status(self) -> P.Status:
        s = P.Status.OK
        if self.estopped:
            s |= P.Status.ESTOP
        if self.holding:
            s |= P.Status.WATCHDOG_HOLD
        if self.limited:
            s |= P.Status.LIMITED
        if self.fault:
            s |= P.Status.FAULT
        if self.booted:
            s |= P.Status.BOOTED
        return s

    def state(self) -> P.ServoState:
        return P.ServoState(self.status(), self.device_time_ms(), self.positions_counts())

    def node_poses(self) -> np.ndarray | None:
        with self._lock:
            return self.servos.node_poses()

    def _latch_estop(self) -> None:
        self.estopped = True
        self.target_mm = self.servos.q_actual

    # ---------------------------------------------------------------- main loop

    def _run(self) -> None:
        while self._worker.running:
            now = self.clock.now_ns()
            if now >= self._next_tick:
                with self._lock:
                    behind = (now - self._next_tick) // self._dt_ns
                    if behind > 5:  # the host machine stalled: do not replay seconds of physics
                        self.stats.overruns += int(behind)
                        self._next_tick += int(behind) * self._dt_ns
                    while self._next_tick <= now:
                        self._physics(self._next_tick)
                        self._next_tick += self._dt_ns
            self._send_due_late()
            wait = self.clock.to_wall_s(self._next_tick - self.clock.now_ns())
            if self._late:
                wait = min(wait, self._late[0][0] - time.monotonic())
            wait = min(max(wait, 0.0), 0.05)
            master = self._master
            if master is None:
                time.sleep(min(wait, 0.005) or 0.001)
                continue
            try:
                r, _, _ = select.select([master], [], [], wait)
            except (OSError, ValueError):
                continue
            if not r:
                if self._parser.pending and time.monotonic() - self._last_rx > self.IDLE_RESYNC_S:
                    with self._lock:
                        for item in self._parser.resync():
                            self._dispatch(item)
                continue
            try:
                data = os.read(master, 4096)
            except BlockingIOError:
                continue
            except OSError:  # pty torn down under us (disconnect) or no reader
                time.sleep(0.001)
                continue
            if data:
                self._last_rx = time.monotonic()
                self._on_bytes(data)

    def _physics(self, t_ns: int) -> None:
        if self._armed and not self.estopped and not self.holding:
            if (t_ns - self._last_cmd_ns) > self.watchdog_ms * 1_000_000:
                self.holding = True
                self.stats.watchdog_trips += 1
                self.target_mm = self.servos.q_actual
        self.servos.step(self.target_mm, self._dt_ns / 1e9)
        evs = self.servos.pop_events()
        self.fault = any(getattr(e, "kind", "") == "jam" for e in evs)
        self.events.extend(evs)
        for hook in self._hooks:
            hook(t_ns, self)

    # ---------------------------------------------------------------- frames in

    def _on_bytes(self, data: bytes) -> None:
        f = self.faults
        if f.drop_rx and self._rng.random() < f.drop_rx:
            self.stats.dropped_rx += 1
            return
        if f.corrupt_rx and self._rng.random() < f.corrupt_rx:
            b = bytearray(data)
            b[int(self._rng.integers(len(b)))] ^= 1 << int(self._rng.integers(8))
            data = bytes(b)
        with self._lock:
            for item in self._parser.feed(data):
                self._dispatch(item)

    def _dispatch(self, item: P.Packet | P.BadFrame) -> None:
        if isinstance(item, P.BadFrame):
            self.stats.bad_crc_rx += 1
            self._reply(P.nack(item.seq, item.cmd, P.Err.BAD_CRC), cache=None)
            return
        self.stats.frames_rx += 1
        self._handle(item)

    def _handle(self, pkt: P.Packet) -> None:
        last_seq, last_cmd, last_payload, last_reply = self._last
        if pkt.seq == last_seq and pkt.cmd == last_cmd and pkt.payload == last_payload:
            self.stats.duplicates += 1
            if pkt.cmd == P.Cmd.SET_TARGETS:
                self._feed_watchdog()
            self._reply(last_reply, cache=None)
            return
        reply = self._execute(pkt)
        self._reply(reply, cache=pkt)

    def _feed_watchdog(self) -> None:
        self._armed = True
        self.holding = False
        self._last_cmd_ns = self.clock.now_ns()

    def _execute(self, pkt: P.Packet) -> bytes:
        n, cmd, pl, seq = self.n_racks, pkt.cmd, pkt.payload, pkt.seq

        def ack(payload: bytes = b"") -> bytes:
            return P.encode(seq, cmd | P.ACK_BIT, payload)

        def nack(err: P.Err) -> bytes:
            self.stats.nacks += 1
            return P.nack(seq, cmd, err)

        if cmd == P.Cmd.PING:
            return ack(pl[:64])
        if cmd == P.Cmd.GET_INFO:
            return ack(P.pack_info(P.FirmwareInfo(P.PROTOCOL_VERSION, n, self.watchdog_ms, self.cfg.name)))
        if cmd == P.Cmd.READ_STATE:
            return ack(P.pack_state(self.state()))
        if cmd == P.Cmd.SET_TARGETS:
            if len(pl) != 4 * n:
                return nack(P.Err.BAD_LENGTH)
            if self.estopped:
                return nack(P.Err.ESTOPPED)
            return ack(P.pack_state(self._set_targets(P.unpack_counts(pl, n).astype(np.float64), seq)))
        if cmd == P.Cmd.SET_LIMITS:
            if len(pl) != 8 * n:
                return nack(P.Err.BAD_LENGTH)
            lo, hi = P.unpack_limits(pl, n)
            if np.any(lo > hi):
                return nack(P.Err.BAD_VALUE)
            self.limits_lo, self.limits_hi = lo.astype(np.float64), hi.astype(np.float64)
            return ack()
        if cmd == P.Cmd.SET_WATCHDOG:
            if len(pl) != 2:
                return nack(P.Err.BAD_LENGTH)
            (ms,) = struct.unpack("<H", pl)
            if ms < P.MIN_WATCHDOG_MS:
                return nack(P.Err.BAD_VALUE)
            self.watchdog_ms = ms
            self.booted = False
            return ack()
        if cmd == P.Cmd.ESTOP:
            self._latch_estop()
            return ack()
        if cmd == P.Cmd.CLEAR_ESTOP:
            self.estopped = False
            self.holding = False
            self.target_mm = self.servos.q_actual
            return ack()
        return nack(P.Err.UNKNOWN_CMD)

    def _set_targets(self, counts: np.ndarray, seq: int) -> P.ServoState:
        """Clamp to the limits and the travel, feed the watchdog; the state to reply with.

        A command that ends a watchdog hold still reports WATCHDOG_HOLD in its reply, so a host that
        only sends SET_TARGETS learns of every hold (the flag clears for the replies after it).
        """
        clamped = np.clip(counts, self.limits_lo, self.limits_hi)
        mm = (clamped - self.true_offsets) / self.true_scale
        mm_c = np.clip(mm, self.cfg.travel_min_mm, self.cfg.travel_max_mm)
        self.limited = bool(np.any(clamped != counts) or np.any(mm_c != mm))
        self.target_mm = mm_c
        held = self.holding
        self._feed_watchdog()
        self.stats.set_targets += 1
        self.command_log.append((self.clock.now_ns(), seq))
        state = self.state()
        if held:
            state = P.ServoState(state.status | P.Status.WATCHDOG_HOLD, state.device_time_ms, state.positions)
        return state

    # ---------------------------------------------------------------- frames out

    def _reply(self, frame: bytes, cache: P.Packet | None) -> None:
        if cache is not None:
            self._last = (cache.seq, cache.cmd, cache.payload, frame)
        f = self.faults
        rng = self._rng
        self.stats.replies += 1
        if f.drop_tx and rng.random() < f.drop_tx:
            self.stats.dropped_tx += 1
            return
        if f.corrupt_tx and rng.random() < f.corrupt_tx:
            b = bytearray(frame)
            b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
            frame = bytes(b)
        if f.garbage_prob and rng.random() < f.garbage_prob:
            frame = rng.integers(0, 256, int(rng.integers(1, f.garbage_max + 1))).astype(np.uint8).tobytes() + frame
        if f.late_prob and rng.random() < f.late_prob:
            self._late_n += 1
            heapq.heappush(self._late, (time.monotonic() + f.late_s, self._late_n, frame))
            return
        self._write(frame)

    def _send_due_late(self) -> None:
        now = time.monotonic()
        while self._late and self._late[0][0] <= now:
            _, _, frame = heapq.heappop(self._late)
            self._write(frame)

    def _write(self, data: bytes) -> None:
        master = self._master
        if master is None:
            return
        try:
            os.write(master, data)  # non-blocking: a full buffer loses bytes, like a UART
        except OSError:
            self.stats.dropped_tx += 1

    def metadata(self) -> dict[str, Any]:
        return {"firmware": self.cfg.name, "emulated": True, **self.servos.metadata()}
