"""The SCADA export: a pymodbus server over TCP and/or RTU serving the register map.

Built on pymodbus' ``SimDevice``/``SimData`` datastore (the older
``ModbusSlaveContext`` family is deprecated in 3.16). Registers are not
pushed into the datastore at publish time; instead the device's ``action``
hook, which pymodbus awaits on the event loop right before it slices the
registers for a response, copies in the image of the latest snapshot. A
response is therefore always cut from one snapshot (one ``t_gps_ns``), and a
producer publishing at 1 kHz costs nothing until somebody reads.

In front of pymodbus sits a small request check, because SCADA robustness is
decided by the corner cases:

- function codes other than 02, 03, 04 (and 06, 16 when writes are enabled)
  get exception 01 with the request's own function code (pymodbus would
  answer an unknown code with function 0x80);
- a wrong quantity or byte count gets 03, an address outside the map 02, a
  write that splits a float32 02, a threshold or datum outside its range 03;
- a TCP frame whose MBAP header is impossible (protocol id not 0, length
  outside 2..254) closes that connection: Modbus/TCP has no resync marker,
  so the rest of the stream cannot be trusted. Other connections go on;
- on RTU a frame for another unit id (or a broadcast) gets silence, as the
  bus requires; the TCP server answers any unit id (the spec's advice for
  a device addressed by its IP address);
- several requests in one TCP segment (pipelining) are all answered, in order;
  a connection has at most :data:`MAX_PENDING_PER_CONNECTION` requests waiting for their
  answer, and while it has (or while its answers are not being read) its further bytes are
  not read: TCP holds a client back that pipelines without reading, so it cannot fill the
  box's memory nor queue itself ahead of the other clients;
- answers are rate-limited over all connections (``max_requests_per_s``), so
  a client polling flat out cannot starve the appliance's other threads.

Thread model: the server runs on one asyncio loop, either the caller's
(:meth:`ModbusExport.start_async`) or its own thread
(:meth:`ModbusExport.start`). :class:`~firmware_host.live_state.LiveState`
and :class:`~firmware_host.alarms.ThresholdStore` are the only objects
shared with other threads, and both are thread-safe.
"""
from __future__ import annotations

import asyncio
import ipaddress
import logging
import math
import struct
import threading
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field

from pymodbus.constants import ExcCodes
from pymodbus.framer import FramerRTU, FramerType
from pymodbus.pdu import DecodePDU, ExceptionResponse
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler
from pymodbus.simulator import DataType, SimData, SimDevice

from . import config
from .alarms import ThresholdError, ThresholdStore
from .datum import DatumError, DatumStore
from .holding_writes import apply_holding_writes
from .config import Config
from .errors import ConfigError, MidspanError
from .live_state import LiveState
from .modbus_map import (
    DISCRETE_INPUT_COUNT, HOLDING_REGISTER_COUNT, INPUT_REGISTER_COUNT, MAX_READ_BITS,
    MAX_READ_REGISTERS, MAX_WRITE_REGISTERS, MisalignedAccess, RegisterCodec, RegisterImage,
    WordOrder, word_order,
)

log = logging.getLogger(__name__)

READ_FUNCTIONS = (2, 3, 4)
WRITE_FUNCTIONS = (6, 16)
_TABLE_OF_FUNCTION = {2: DISCRETE_INPUT_COUNT, 3: HOLDING_REGISTER_COUNT, 4: INPUT_REGISTER_COUNT,
                      6: HOLDING_REGISTER_COUNT, 16: HOLDING_REGISTER_COUNT}


class ModbusError(MidspanError):
    """The Modbus export cannot start (port in use, serial device missing, ...)."""


# ---- configuration ---------------------------------------------------------
# The settings and their defaults are the configuration's (``config.KEYS``,
# checked by ``config.validate``); these classes only carry them, typed.

@dataclass(frozen=True)
class TcpConfig:
    enabled: bool
    bind: str
    port: int  # 0: the system picks a free one (tests); see tcp_address once started


@dataclass(frozen=True)
class RtuConfig:
    enabled: bool
    port: str
    baudrate: int
    parity: str
    stopbits: int
    unit_id: int
    # RTU mode always sends 8 data bits (Modbus over Serial Line V1.02, 2.5.1):
    # a property of the protocol, not a setting.
    bytesize: int = 8


@dataclass(frozen=True)
class ModbusConfig:
    """The server's settings: the ``[modbus]`` section of a validated configuration.

    Build it with :meth:`from_config`; :meth:`from_dict` takes a ``[modbus]``
    table (and optionally the ``[alarms]`` values as ``thresholds``) over
    the configuration's defaults and checks it the same way.
    """

    tcp: TcpConfig
    rtu: RtuConfig
    word_order: WordOrder
    allow_writes: bool
    # Answers per second over all connections (0 = unlimited). Requests
    # beyond it wait, which bounds the server's share of the interpreter so
    # a client polling flat out cannot starve the acquisition threads.
    max_requests_per_s: float
    allowed_clients: tuple[str, ...]  # IPs or CIDR networks; empty = anyone
    thresholds_file: str | None  # where written thresholds persist; None = nowhere
    thresholds: Mapping[str, float] = field(default_factory=dict)  # initial values

    @classmethod
    def from_config(cls, cfg: Config) -> "ModbusConfig":
        """From a validated :class:`firmware_host.config.Config` (its ``modbus`` and ``alarms`` keys)."""
        m = cfg.section("modbus")
        return cls(tcp=TcpConfig(**m["tcp"]), rtu=RtuConfig(**m["rtu"]),
                   word_order=word_order(m["word_order"]), allow_writes=m["allow_writes"],
                   max_requests_per_s=float(m["max_requests_per_s"]),
                   allowed_clients=tuple(m["allowed_clients"]),
                   thresholds_file=m["thresholds_file"] or None,  # "" in the schema: not persisted
                   thresholds=cfg.section("alarms"))

    @classmethod
    def from_dict(cls, d: Mapping | None, where: str = "modbus") -> "ModbusConfig":
        """A ``[modbus]`` table over the configuration's defaults; ``ConfigError`` names the key that is wrong.

        ``thresholds`` in ``d`` stands for the ``[alarms]`` section.
        """
        d = dict(d or {})
        data: dict = {"modbus": d}
        thresholds = d.pop("thresholds", None)
        if thresholds:
            data["alarms"] = dict(thresholds)
        return cls.from_config(config.validate(data, source=where))


# Where ``simulate`` and ``modbus-serve`` serve unless told otherwise: this
# machine only, on an unprivileged port (502 needs CAP_NET_BIND_SERVICE);
# they override the configuration's modbus.tcp.bind and modbus.tcp.port with it.
LOCAL_BIND = "127.0.0.1"
LOCAL_PORT = 5020


# ---- request checks (pure) --------------------------------------------------

def check_request_pdu(pdu: bytes, *, writes_enabled: bool) -> int | None:
    """The Modbus exception code a request PDU (function code + data) deserves, or None if pymodbus may serve it.

    Quantity and byte-count errors are 03 and addresses outside the map 02,
    as the Modbus application protocol (section 6) specifies for each function.
    """
    if not pdu:
        return ExcCodes.ILLEGAL_FUNCTION
    fc = pdu[0]
    if fc not in READ_FUNCTIONS and not (writes_enabled and fc in WRITE_FUNCTIONS):
        return ExcCodes.ILLEGAL_FUNCTION
    size = _TABLE_OF_FUNCTION[fc]
    if fc in READ_FUNCTIONS:
        if len(pdu) != 5:
            return ExcCodes.ILLEGAL_VALUE
        address, count = struct.unpack(">HH", pdu[1:5])
        if not 1 <= count <= (MAX_READ_BITS if fc == 2 else MAX_READ_REGISTERS):
            return ExcCodes.ILLEGAL_VALUE
        return ExcCodes.ILLEGAL_ADDRESS if address + count > size else None
    if fc == 6:
        if len(pdu) != 5:
            return ExcCodes.ILLEGAL_VALUE
        address = struct.unpack(">H", pdu[1:3])[0]
        return ExcCodes.ILLEGAL_ADDRESS if address >= size else None
    # fc 16
    if len(pdu) < 6:
        return ExcCodes.ILLEGAL_VALUE
    address, count, nbytes = struct.unpack(">HHB", pdu[1:6])
    if not 1 <= count <= MAX_WRITE_REGISTERS or nbytes != 2 * count or len(pdu) != 6 + nbytes:
        return ExcCodes.ILLEGAL_VALUE
    return ExcCodes.ILLEGAL_ADDRESS if address + count > size else None


def rtu_request_frame(buf: bytes) -> tuple[int, int, bytes] | None:
    """(frame length, unit id, PDU) of a complete, CRC-valid request of a supported function at the start of ``buf``."""
    if len(buf) < 4:
        return None
    fc = buf[1]
    if fc in (2, 3, 4, 6):
        size = 8
    elif fc == 16 and len(buf) >= 7:
        size = 9 + buf[6]
    else:
        return None
    if len(buf) < size or not FramerRTU.check_CRC(buf[:size - 2], int.from_bytes(buf[size - 2:size], "big")):
        return None
    return size, buf[0], buf[1:size - 2]


def _rtu_encode(unit: int, pdu: bytes) -> bytes:
    frame = bytes((unit,)) + pdu
    return frame + FramerRTU.compute_CRC(frame).to_bytes(2, "big")


# ---- the server -------------------------------------------------------------

class RateLimit:
    """Token bucket of ``rate_per_s`` answers with a burst of a tenth of a second (not thread-safe: loop only).

    :meth:`reserve` takes one token and returns how long the caller must
    wait for it; waits are handed out in call order, so answers keep their order.
    """

    def __init__(self, rate_per_s: float, clock=time.monotonic) -> None:
        self.rate = float(rate_per_s)
        self.burst = max(1.0, self.rate / 10)
        self.clock = clock
        self.tokens = self.burst
        self.t = clock()

    def reserve(self) -> float:
        if self.rate <= 0:
            return 0.0
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate) - 1.0
        self.t = now
        return 0.0 if self.tokens >= 0 else -self.tokens / self.rate


@dataclass
class ModbusStats:
    """Counters for supervision (read them from any thread; they are only incremented on the loop)."""

    requests: int = 0
    exceptions: Counter = field(default_factory=Counter)   # exception code -> count
    rejected_connections: int = 0
    dropped_frames: int = 0
    other_unit_frames: int = 0
    threshold_writes: int = 0
    datum_writes: int = 0


class ModbusExport:
    """The appliance's Modbus server(s).

    ``ModbusExport(config, live_state, thresholds=store, datum=datum_store)`` then either
    ``start()``/``stop()`` (own thread) or ``await start_async()``/
    ``await stop_async()`` (caller's loop). Also a context manager.
    """

    def __init__(self, config: ModbusConfig | Mapping | None, live: LiveState,
                 thresholds: ThresholdStore | None = None, datum: DatumStore | None = None,
                 utc_clock=time.time_ns) -> None:
        self.config = config if isinstance(config, ModbusConfig) else ModbusConfig.from_dict(config)
        if not (self.config.tcp.enabled or self.config.rtu.enabled):
            raise ConfigError("modbus: neither tcp.enabled nor rtu.enabled is set")
        self.live = live
        self.thresholds = thresholds if thresholds is not None else ThresholdStore(
            self.config.thresholds_file, self.config.thresholds)
        # without a store (a bare server): datum writes are held in memory only
        self.datum = datum if datum is not None else DatumStore()
        self.utc_clock = utc_clock  # stamps a datum written over Modbus
        self.codec = RegisterCodec(self.config.word_order)
        self._networks = tuple(ipaddress.ip_network(c, strict=False) for c in self.config.allowed_clients)
        self.stats = ModbusStats()
        self._limit = RateLimit(self.config.max_requests_per_s)
        self._decoder = DecodePDU(True)
        # Only the functions this device implements reach pymodbus' decoder
        # (the RTU framer uses it to find frame boundaries, too).
        self._decoder.pdu_table = {fc: DecodePDU.pdu_table[fc] for fc in READ_FUNCTIONS + WRITE_FUNCTIONS}
        self._image_cache: tuple[object, RegisterImage] | None = None
        self._refusal_logged: dict[str, float] = {}  # kind of refusal -> monotonic s it was last logged
        self._hr_cache: tuple[object, tuple[int, ...]] | None = None
        self._servers: list = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stopped: asyncio.Event | None = None
        self.tcp_address: tuple[str, int] | None = None

    # -- datastore -----------------------------------------------------------

    def _device(self) -> SimDevice:
        zero_bits = [False] * 16
        return SimDevice(
            id=0,  # pymodbus falls back to device 0 for every unit id; RTU filtering is ours
            simdata=(
                [SimData(address=0, values=zero_bits, datatype=DataType.BITS)],   # coils: unreachable
                [SimData(address=0, values=zero_bits, datatype=DataType.BITS)],
                [SimData(address=0, values=list(self._holding_image()),
                         datatype=DataType.REGISTERS)],
                [SimData(address=0, values=[0] * INPUT_REGISTER_COUNT, datatype=DataType.REGISTERS)],
            ),
            action=self._action,
        )

    def image(self) -> RegisterImage:
        """The register image of the latest snapshot (encoded once per snapshot)."""
        snap = self.live.latest()
        cached = self._image_cache
        if cached is None or cached[0] is not snap:
            cached = (snap, self.codec.encode_snapshot(snap))
            self._image_cache = cached
        return cached[1]

    def _holding_image(self) -> tuple[int, ...]:
        key = (self.thresholds.current(), self.datum.current())
        cached = self._hr_cache
        if cached is None or cached[0][0] is not key[0] or cached[0][1] is not key[1]:
            d = key[1]
            cached = (key, self.codec.encode_holding(key[0], math.nan if d is None else d.height_m))
            self._hr_cache = cached
        return cached[1]

    def _write_holding(self, changes: dict[str, float]) -> ExcCodes | None:
        """Apply a decoded holding write (``holding_writes``: every value checked first, then applied)."""
        try:
            applied = apply_holding_writes(changes, self.thresholds, self.datum, int(self.utc_clock()), "modbus")
        except (ThresholdError, DatumError) as exc:
            log.info("modbus write refused: %s", exc)
            return ExcCodes.ILLEGAL_VALUE
        except OSError as exc:
            log.error("modbus write not persisted: %s", exc)
            return ExcCodes.DEVICE_FAILURE
        self.stats.threshold_writes += bool(applied.thresholds)
        self.stats.datum_writes += applied.datum is not None
        return None

    async def _action(self, function_code: int, start_address: int, address: int, count: int,
                      registers: list[int], set_values) -> ExcCodes | None:
        # Runs on the loop, just before pymodbus slices ``registers`` for the
        # response; nothing awaits in between, so the slice is one snapshot.
        if function_code == 4:
            registers[:INPUT_REGISTER_COUNT] = self.image().input_registers
        elif function_code == 2:
            bits = self.image().discrete_inputs
            registers[0] = sum(1 << i for i, b in enumerate(bits) if b)
        elif function_code == 3:
            registers[:HOLDING_REGISTER_COUNT] = self._holding_image()
        elif function_code in WRITE_FUNCTIONS:
            if not self.config.allow_writes:
                return ExcCodes.ILLEGAL_FUNCTION
            current = self._holding_image()
            registers[:HOLDING_REGISTER_COUNT] = current
            try:
                changes = self.codec.decode_holding_write(address, list(set_values), current)
            except MisalignedAccess as exc:
                log.info("modbus write refused: %s", exc)
                return ExcCodes.ILLEGAL_ADDRESS
            return self._write_holding(changes)
        return None

    def client_allowed(self, host: str | None) -> bool:
        if not self._networks:
            return True
        try:
            ip = ipaddress.ip_address(host or "")
        except ValueError:
            return False
        if ip.version == 6 and ip.ipv4_mapped is not None:
            ip = ip.ipv4_mapped
        return any(ip in net for net in self._networks)

    # -- lifecycle -----------------------------------------------------------

    async def start_async(self) -> None:
        """Start listening on the running loop; raises :class:`ModbusError` if a port cannot be opened."""
        if self._servers:
            raise ModbusError("modbus export already started")
        self._loop = asyncio.get_running_loop()
        try:
            if self.config.tcp.enabled:
                tcp = _TcpServer(self, (self.config.tcp.bind, self.config.tcp.port))
                self._servers.append(tcp)
                try:
                    await tcp.serve_forever(background=True)
                except RuntimeError as exc:
                    raise ModbusError(f"modbus tcp: cannot listen on {self.config.tcp.bind}:"
                                      f"{self.config.tcp.port} ({exc})") from None
                sock = tcp.transport.sockets[0].getsockname()
                self.tcp_address = (sock[0], sock[1])
            if self.config.rtu.enabled:
                rtu = _RtuServer(self)
                self._servers.append(rtu)
                try:
                    await rtu.serve_forever(background=True)
                except Exception as exc:  # pyserial raises SerialException, termios.error, ValueError
                    c = self.config.rtu
                    raise ModbusError(f"modbus rtu: cannot open {c.port} at {c.baudrate} baud, parity {c.parity}, "
                                      f"{c.stopbits} stop bit(s): {exc}") from None
        except BaseException:
            await self.stop_async()
            raise
        log.info("modbus export started: tcp=%s rtu=%s", self.tcp_address,
                 self.config.rtu.port if self.config.rtu.enabled else None)

    async def stop_async(self) -> None:
        servers, self._servers = self._servers, []
        for s in servers:
            await s.shutdown()

    async def serve_forever(self) -> None:
        """Start, run until cancelled, stop: for ``asyncio.create_task`` in the appliance."""
        await self.start_async()
        try:
            await asyncio.Event().wait()
        finally:
            await self.stop_async()

    def start(self, timeout_s: float = 10.0) -> None:
        """Run the server on its own thread and event loop; returns once it listens."""
        if self._thread is not None:
            raise ModbusError("modbus export already started")
        ready = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            self._stopped = asyncio.Event()

            async def main() -> None:
                try:
                    await self.start_async()
                except BaseException as exc:  # handed to the starting thread
                    failure.append(exc)
                    return
                finally:
                    ready.set()
                await self._stopped.wait()
                await self.stop_async()

            try:
                loop.run_until_complete(main())
            finally:
                loop.close()

        self._thread = threading.Thread(target=run, name="modbus-export", daemon=True)
        self._thread.start()
        if not ready.wait(timeout_s):
            raise ModbusError(f"modbus export did not start within {timeout_s} s")
        if failure:
            self._thread.join(timeout_s)
            self._thread = None
            raise failure[0]

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the thread started by :meth:`start`; idempotent."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        if self._loop is not None and self._stopped is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._stopped.set)
        thread.join(timeout_s)
        if thread.is_alive():
            raise ModbusError(f"modbus export did not stop within {timeout_s} s")

    def __enter__(self) -> "ModbusExport":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class _TcpServer(ModbusTcpServer):
    def __init__(self, export: ModbusExport, address: tuple[str, int]) -> None:
        super().__init__(export._device(), address=address)
        self.export = export
        self.decoder = export._decoder

    def callback_new_connection(self):
        return _Handler(self, self.export, serial=False)


class _RtuServer(ModbusSerialServer):
    def __init__(self, export: ModbusExport) -> None:
        c = export.config.rtu
        super().__init__(export._device(), framer=FramerType.RTU, port=c.port, baudrate=c.baudrate,
                         parity=c.parity, stopbits=c.stopbits, bytesize=c.bytesize)
        self.export = export
        self.decoder = export._decoder

    def callback_new_connection(self):
        return _Handler(self, self.export, serial=True)


_TCP_RECV_BUFFER_BYTES = 256 * 1024 + 260  # asyncio's largest recv() + one Modbus/TCP ADU
#: Requests of one connection taken in and not yet answered, at most (Modbus/TCP leaves the
#: number of outstanding transactions to the device; a SCADA master pipelines a few).
MAX_PENDING_PER_CONNECTION = 16
#: TCP clients served at once, at most: a SCADA network has a few masters, and each connection
#: holds a file descriptor of the box's process (a systemd service's soft limit is 1024), which
#: the recorder, the receiver and the status page need as well. One past it is closed at once.
MAX_TCP_CONNECTIONS = 32
#: Refusals of connections (past the cap, or not in allowed_clients) are logged at most this often,
#: each kind apart (a client retrying in a loop must not fill the journal).
REFUSAL_LOG_EVERY_S = 10.0


class _Handler(ServerRequestHandler):
    """One connection (TCP) or the serial line (RTU), with the checks described in the module docstring."""

    def __init__(self, owner, export: ModbusExport, serial: bool) -> None:
        super().__init__(owner, owner.trace_packet, owner.trace_pdu, owner.trace_connect)
        self.export = export
        self.serial = serial
        if not serial:
            # pymodbus empties its receive buffer, silently, when it holds more
            # than one frame's size (264 bytes) before callback_data runs: a
            # client pipelining more than that in one segment lost every request
            # in it, and bytes left of a cut frame were read as an MBAP header.
            # callback_data consumes every complete frame, so the buffer holds
            # at most one read (asyncio recv()s up to 256 KiB) and a partial ADU.
            self.max_buffer_size = _TCP_RECV_BUFFER_BYTES
        self._pending: set[asyncio.Task] = set()  # this connection's requests not yet answered
        self._reads: set[asyncio.Task] = set()  # those of them that change nothing
        self._write_paused = False  # the transport's buffer is full: the client is not reading
        self._reading_paused = False

    # -- back-pressure: a connection gets no further than a few requests ahead of its answers

    def _busy(self) -> bool:
        return len(self._pending) >= MAX_PENDING_PER_CONNECTION or self._write_paused

    def _schedule(self, coro, read: bool = True) -> None:
        task = self.loop.create_task(coro)
        self._pending.add(task)
        if read:
            self._reads.add(task)
        task.add_done_callback(self._answered)

    def _answered(self, task: asyncio.Task) -> None:
        self._pending.discard(task)
        self._reads.discard(task)
        self._resume_if_free()

    def _hold(self) -> None:
        if not self._reading_paused and self.transport is not None and not self.serial:
            self._reading_paused = True
            self.transport.pause_reading()

    def _resume_if_free(self) -> None:
        if not self._reading_paused or self._busy() or self.transport is None:
            return
        self._reading_paused = False
        self.transport.resume_reading()
        if self.recv_buffer:  # the requests read before the pause, not yet taken in
            used = self.callback_data(self.recv_buffer, None)
            self.recv_buffer = self.recv_buffer[used:]

    def pause_writing(self) -> None:  # asyncio: the transport's write buffer is over its high-water mark
        self._write_paused = True
        self._hold()

    def resume_writing(self) -> None:
        self._write_paused = False
        self._resume_if_free()

    def connection_lost(self, exc) -> None:
        # the answers to reads a closed connection waits for would only take other clients'
        # turns (a write it sent is still applied)
        for task in list(self._reads):
            task.cancel()
        super().connection_lost(exc)

    def connection_made(self, transport) -> None:
        if not self.serial:
            peer = transport.get_extra_info("peername")
            host = peer[0] if peer else None
            if not self.export.client_allowed(host):
                self._refuse(transport, f"connection from {host} refused (not in allowed_clients)", "allowed")
                return
            # (this connection is already among the listener's)
            if self.listener is not None and len(self.listener.active_connections) > MAX_TCP_CONNECTIONS:
                self._refuse(transport, f"connection from {host} refused: {MAX_TCP_CONNECTIONS} clients "
                                        f"connected already", "cap")
                return
        super().connection_made(transport)

    def _refuse(self, transport, why: str, kind: str) -> None:
        """Close a connection refused for ``kind`` of reason; logged at most once every
        ``REFUSAL_LOG_EVERY_S`` per kind (a host retrying in a loop must not fill the journal,
        nor one kind of refusal hide the other), the count of all refusals in each line."""
        stats = self.export.stats
        stats.rejected_connections += 1
        now = time.monotonic()
        if now - self.export._refusal_logged.get(kind, -math.inf) >= REFUSAL_LOG_EVERY_S:
            self.export._refusal_logged[kind] = now
            log.warning("modbus: %s (%d refused so far)", why, stats.rejected_connections)
        if self.listener is not None:
            self.listener.active_connections.pop(self.unique_id, None)
        transport.abort()

    def send(self, data: bytes, addr: tuple | None = None) -> None:
        # pymodbus' send() empties the receive buffer (a client's lockstep of
        # request and response); a server answering pipelined requests may
        # hold the first bytes of the next one there, and dropping them made
        # the rest of that frame be read as an MBAP header. Keep them.
        pending = self.recv_buffer
        super().send(data, addr)
        self.recv_buffer = pending

    def _exception(self, pdu: bytes, code: int, unit: int, tid: int = 0) -> None:
        self.export.stats.exceptions[int(code)] += 1
        body = bytes(((pdu[0] if pdu else 0) | 0x80, int(code)))
        if self.serial:
            frame = _rtu_encode(unit, body)
        else:
            frame = struct.pack(">HHHB", tid, 0, len(body) + 1, unit) + body
        # A task like the requests already scheduled, so that pipelined
        # requests are answered in the order they came (and rate-limited alike).
        self._schedule(self._send_exception(frame))

    async def _send_exception(self, frame: bytes) -> None:
        if wait_s := self.export._limit.reserve():
            await asyncio.sleep(wait_s)
        if self.transport is not None:
            self.send(frame)

    def callback_data(self, data: bytes, addr: tuple | None = None) -> int:
        if self.serial:
            return self._rtu_data(data, addr)
        # Modbus/TCP allows several outstanding requests; serve every complete
        # frame in the buffer, not only the first (pymodbus would leave the
        # rest until more bytes arrive).
        used = 0
        while used < len(data) and self.transport is not None:
            if self._busy():  # the rest stays in the buffer until answers go out
                self._hold()
                break
            n = self._tcp_frame(data[used:], addr)
            if n == 0:
                break
            used += n
        return used

    def _delegate(self, data: bytes, addr) -> int:
        """Let pymodbus decode one frame; serve the decoded request as its own task."""
        n = super().callback_data(data, addr)
        pdu, self.last_pdu = self.last_pdu, None
        if pdu is not None:
            # The request travels with its task instead of through
            # ``self.last_pdu``, which the next frame would overwrite.
            self._schedule(self._serve(pdu, addr), read=pdu.function_code not in WRITE_FUNCTIONS)
        return n

    def handle_later(self) -> None:
        """Disabled: requests are scheduled by :meth:`_delegate`."""

    def _tcp_frame(self, data: bytes, addr) -> int:
        if len(data) < 7:
            return 0  # MBAP header incomplete: wait for more
        tid, pid, length, unit = struct.unpack(">HHHB", data[:7])
        if pid != 0 or not 2 <= length <= 254:
            self.export.stats.dropped_frames += 1
            log.warning("modbus tcp: impossible MBAP header %s, closing the connection", data[:7].hex())
            if self.transport:
                self.transport.abort()
            return len(data)
        end = 6 + length
        if len(data) < end:
            return 0
        pdu = data[7:end]
        self.export.stats.requests += 1
        code = check_request_pdu(pdu, writes_enabled=self.export.config.allow_writes)
        if code is not None:
            self._exception(pdu, code, unit, tid)
            return end
        used = self._delegate(data[:end], addr)
        return used or end

    def _rtu_data(self, data: bytes, addr) -> int:
        unit_id = self.export.config.rtu.unit_id
        frame = rtu_request_frame(data)
        if frame is None:
            # An unknown function has no known length; a burst that is one
            # CRC-valid frame is still recognisable and gets exception 01.
            if len(data) >= 4 and FramerRTU.check_CRC(data[:-2], int.from_bytes(data[-2:], "big")) \
                    and data[1] not in READ_FUNCTIONS + WRITE_FUNCTIONS and not data[1] & 0x80:
                if data[0] == unit_id:
                    self.export.stats.requests += 1
                    self._exception(data[1:-2], ExcCodes.ILLEGAL_FUNCTION, unit_id)
                else:
                    self.export.stats.other_unit_frames += 1
                return len(data)
            return self._delegate(data, addr)
        size, unit, pdu = frame
        if unit != unit_id:
            self.export.stats.other_unit_frames += 1
            return size  # another device's frame (or a broadcast): stay silent
        self.export.stats.requests += 1
        code = check_request_pdu(pdu, writes_enabled=self.export.config.allow_writes)
        if code is not None:
            self._exception(pdu, code, unit)
            return size
        return self._delegate(data, addr)

    async def _serve(self, pdu, addr) -> None:
        if self.serial and pdu.dev_id != self.export.config.rtu.unit_id:
            self.export.stats.other_unit_frames += 1   # found by pymodbus' frame hunting
            return
        if wait_s := self.export._limit.reserve():
            await asyncio.sleep(wait_s)
        try:
            response = await pdu.datastore_update(self.server.context, pdu.dev_id)
        except Exception:  # a datastore bug must cost one answer, not the server
            log.exception("modbus: request %s failed", pdu)
            response = ExceptionResponse(pdu.function_code, ExcCodes.DEVICE_FAILURE)
        response.transaction_id = pdu.transaction_id
        response.dev_id = pdu.dev_id
        self.server_send(response, addr)

    def server_send(self, pdu, addr):
        if isinstance(pdu, ExceptionResponse):
            self.export.stats.exceptions[int(pdu.exception_code)] += 1
        super().server_send(pdu, addr)
