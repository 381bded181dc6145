"""A small wrapper over zenoh-python: one ``Node`` per process.

A Node opens a Zenoh session from a ``BusConfig`` (mode, endpoints, an optional Zenoh JSON5 file for TLS,
authentication and access control), declares a liveliness token at ``alive/<process>``, publishes a
``Health`` message once a second, and offers publishers and subscribers by topic (common/topics.py: the
topic gives the key, the message type and whether frames may drop). Decoding happens here: an invalid
payload is dropped, counted per key in health, and logged once per key; it never reaches the process and
never raises into Zenoh.

Frames are consumed latest-only (``Node.latest``: a ring of one); subscriber callbacks only decode and
hand over, the work happens in the process's main loop. ``mode="memory"`` joins an in-process hub
instead of a router (common/memory_bus.py), for unit tests of a process frame by frame.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

from vnav.common import bounded_load, memory_bus, sdnotify
from vnav.common.errors import VnavError
from vnav.common.keys import Keys, check_name
from vnav.common.messages import DecodeError, Health, Message
from vnav.common.topics import HEALTH, Topic

log = logging.getLogger("vnav.bus")
M = TypeVar("M", bound=Message)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("client", "peer", "router", "memory")  # memory: in-process, for unit tests (common/memory_bus.py)


@dataclass
class BusConfig:
    """Where and how a process joins the bus."""

    robot: str = "sim"
    mode: str = "client"
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    listen: list[str] = field(default_factory=list)
    zenoh_config: str | None = None  # a Zenoh JSON5 file (TLS, auth, ACL); our fields override it

    def __post_init__(self):
        check_name("robot id", self.robot)
        if self.mode not in MODES:
            raise VnavError(f"bad Zenoh mode {self.mode!r}: use one of {', '.join(MODES)}")
        for ep in [*self.connect, *self.listen]:
            if not isinstance(ep, str) or "/" not in ep:
                raise VnavError(f"bad Zenoh endpoint {ep!r}: expected e.g. tcp/127.0.0.1:7447")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BusConfig:
        mode = getattr(args, "mode", None) or "client"
        connect = list(getattr(args, "connect", None) or [])
        listen = list(getattr(args, "listen", None) or [])
        if mode == "client" and not connect:
            connect = [DEFAULT_ENDPOINT]
        return cls(
            robot=args.robot,
            mode=mode,
            connect=connect,
            listen=listen,
            zenoh_config=getattr(args, "zenoh_config", None),
        )

    def to_args(self) -> list[str]:
        out = ["--robot", self.robot, "--mode", self.mode]
        for ep in self.connect:
            out += ["--connect", ep]
        for ep in self.listen:
            out += ["--listen", ep]
        if self.zenoh_config:
            out += ["--zenoh-config", self.zenoh_config]
        return out

    def zenoh(self):
        """The zenoh.Config for this bus: the JSON5 file if any, then our mode and endpoints."""
        import zenoh

        if self.zenoh_config:
            path = Path(self.zenoh_config)
            if not path.is_file():
                raise VnavError(f"Zenoh config file {path} not found")
            bounded_load.check_json5_file(path)  # Zenoh's parser would overflow its stack on a deep one
            try:
                conf = zenoh.Config.from_file(str(path))
            except Exception as e:
                raise VnavError(f"Zenoh config file {path}: {bounded_load.zenoh_config_problem(str(e))}") from None
        else:
            conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        # Never rely on multicast scouting: parallel runs on one host must not hear each other.
        conf.insert_json5("scouting/multicast/enabled", "false")
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        elif self.mode != "router":
            conf.insert_json5("listen/endpoints", "[]")
        return conf


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """The options every process and bus tool shares. Defaults may come from ``--profile``."""
    g = p.add_argument_group("bus")
    g.add_argument("--profile", help="a TOML profile: robot id, Zenoh endpoints and this process's parameters")
    g.add_argument("--robot", default=os.environ.get("VNAV_ROBOT", "sim"), help="robot id (key prefix vnav/<id>/)")
    g.add_argument("--mode", choices=MODES, default=None, help="Zenoh mode (default client)")
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT})",
    )
    g.add_argument("--listen", action="append", metavar="ENDPOINT", help="Zenoh endpoint to listen on")
    g.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config (TLS, authentication, ACL)")


def tcp_endpoint(ep: str) -> tuple[str, int] | None:
    """(host, port) of a ``tcp/host:port`` endpoint, else None."""
    if not ep.startswith("tcp/"):
        return None
    host, _, port = ep[4:].rpartition(":")
    try:
        return host.strip("[]"), int(port.split("#")[0])
    except ValueError:
        return None


def wait_port(host: str, port: int, timeout: float) -> bool:
    """True once something accepts TCP connections there (the router is up), False after ``timeout``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def percentile(values, q: float) -> float:
    if not values:
        return 0.0
    s = sorted(values)
    i = min(len(s) - 1, max(0, round(q / 100.0 * (len(s) - 1))))
    return float(s[i])


class Counters:
    """What a process reports in health. Thread-safe; callbacks and the main loop both count."""

    def __init__(self):
        self.lock = threading.Lock()
        self.msgs_in = 0
        self.msgs_out = 0
        self.dropped = 0
        self.invalid = 0
        self.invalid_by_key: dict[str, int] = {}
        self.window_counts: dict[str, int] = {}
        self.proc_ms: deque[float] = deque(maxlen=1000)

    def count(self, name: str, n: int = 1):
        with self.lock:
            self.window_counts[name] = self.window_counts.get(name, 0) + n

    def take_window(self) -> dict[str, int]:
        with self.lock:
            w, self.window_counts = self.window_counts, {}
            return w


class Publisher:
    """A typed publisher: ``put(msg)`` assigns ``seq`` (and ``stamp_ns`` when it is 0)."""

    def __init__(self, node: Node, key: str, congestion_drop: bool):
        import zenoh

        self.node = node
        self.key = key
        self.rel = node.keys.rel(key)
        cc = zenoh.CongestionControl.DROP if congestion_drop else zenoh.CongestionControl.BLOCK
        self._pub = node.session.declare_publisher(key, congestion_control=cc, express=not congestion_drop)
        self.seq = 0
        self._lock = threading.Lock()

    def put(self, msg: Message) -> Message:
        with self._lock:
            self.seq += 1
            msg.seq = self.seq
        if msg.stamp_ns == 0:
            msg.stamp_ns = time.time_ns()
        self.put_raw(msg.encode())
        return msg

    def put_raw(self, payload: bytes) -> None:
        self._pub.put(payload)
        c = self.node.counters
        with c.lock:
            c.msgs_out += 1
        c.count("out:" + self.rel)

    def undeclare(self):
        try:
            self._pub.undeclare()
        except Exception:  # session already closed
            pass


class Latest(Generic[M]):
    """A ring of one: the newest valid message, or None. A message replaced before it is taken is
    counted as dropped (a slow stage drops stale frames; it never queues them)."""

    def __init__(self):
        self._cond = threading.Condition()
        self._msg: M | None = None
        self._fresh = False
        self.received = 0

    def _offer(self, msg: M) -> bool:
        with self._cond:
            stale = self._fresh
            self._msg, self._fresh = msg, True
            self.received += 1
            self._cond.notify_all()
            return stale

    def take(self, timeout: float | None = None) -> M | None:
        """The newest message not taken yet, waiting up to ``timeout`` seconds; None if none came."""
        with self._cond:
            if not self._fresh and timeout:
                self._cond.wait_for(lambda: self._fresh, timeout)
            if not self._fresh:
                return None
            self._fresh = False
            return self._msg

    def peek(self) -> M | None:
        """The newest message, taken or not."""
        with self._cond:
            return self._msg


class Node:
    """One process on the bus. Use as a context manager; see the module docstring."""

    def __init__(
        self,
        name: str,
        config: BusConfig,
        *,
        wait_for_router: bool = True,
        health_period_s: float | None = 1.0,
        handle_signals: bool = True,
        liveliness: bool = True,
    ):
        """``health_period_s=None`` and ``liveliness=False`` make a quiet node (tools, tests)."""
        self.name = check_name("process name", name)
        self.config = config
        self.keys = Keys(config.robot)
        self.log = logging.getLogger(f"vnav.{name}")
        self.counters = Counters()
        self.started = time.monotonic()
        self.state = "starting"
        self.detail = ""
        self._stop = threading.Event()
        self._logged_invalid: set[str] = set()
        self._subs: list = []
        self._publishers: list[Publisher] = []
        self._health_period = health_period_s
        self._wait = wait_for_router
        self._handle_signals = handle_signals
        self._liveliness = liveliness
        self._watchdog_s = sdnotify.watchdog_interval_s()
        self._last_watchdog = 0.0
        self.session = None
        self._token = None

    @classmethod
    def client(cls, name: str, config: BusConfig, **overrides) -> Node:
        """A command-line tool's quiet node: no health, no liveliness token, no waiting for a router (a tool
        says itself when nothing answers), and the tool keeps its own signal handling."""
        opts = dict(wait_for_router=False, health_period_s=None, liveliness=False, handle_signals=False)
        return cls(name, config, **{**opts, **overrides})

    # -- lifecycle -----------------------------------------------------------------------------
    def __enter__(self) -> Node:
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def open(self) -> Node:
        if self._handle_signals and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, lambda *_: self.stop())
            signal.signal(signal.SIGINT, lambda *_: self.stop())
            sdnotify.arm_debug_hang()  # test-only, when $VNAV_DEBUG_HANG_SIGNAL is set
        if self.config.mode == "memory":
            self.session = memory_bus.open_session(self.config.connect)
            self.session.hub.on_close(self.stop)
        else:
            self.session = self._open_zenoh()
        if self._liveliness:
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))
        if self.state == "starting":
            self.state = "ok"
        if self._health_period:
            self._health_pub = self.publisher(HEALTH.at(self.name))
            threading.Thread(target=self._health_loop, name="health", daemon=True).start()
        sdnotify.notify("READY=1")
        self.tick()
        return self

    def _open_zenoh(self):
        """A Zenoh session; a client retries every second until its router answers (saying so once)."""
        import zenoh

        zenoh.init_log_from_env_or("error")
        conf = self.config.zenoh()
        said = False
        while True:
            try:
                session = zenoh.open(conf)
                break
            except Exception as e:
                where = ", ".join(self.config.connect or self.config.listen)
                first = str(e).split(" at /")[0].strip()
                if self.config.mode == "router":
                    if "Address already in use" in first:
                        first = "the port is taken (another router, or another program, listens there)"
                    raise VnavError(f"cannot listen on {where}: {first}") from None
                if not self._wait:
                    raise VnavError(f"cannot reach the Zenoh router at {where}: {first}") from None
                if not said:
                    self.log.warning("cannot reach the Zenoh router at %s (%s); retrying every second", where, first)
                    said = True
                if self._stop.wait(1.0):
                    raise VnavError("stopped before the Zenoh router was reachable") from None
                conf = self.config.zenoh()  # a Config is consumed by open
        if said:
            self.log.info("connected to the Zenoh router")
        return session

    def stop(self) -> None:
        """Ask the main loop to end (signal handlers call this)."""
        self._stop.set()

    @property
    def running(self) -> bool:
        return not self._stop.is_set()

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds``; True if the node was stopped meanwhile."""
        return self._stop.wait(seconds)

    def close(self) -> None:
        self._stop.set()
        if self.session is None:
            return
        sdnotify.notify("STOPPING=1")
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        for p in self._publishers:
            p.undeclare()
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
        try:
            self.session.close()
        except Exception:
            pass
        self.session = None

    def tick(self) -> None:
        """Main-loop heartbeat: feeds systemd's watchdog while the loop runs."""
        if self._watchdog_s is None:
            return
        now = time.monotonic()
        if now - self._last_watchdog >= self._watchdog_s:
            self._last_watchdog = now
            sdnotify.notify("WATCHDOG=1")

    def set_state(self, state: str, detail: str = "") -> None:
        """Health state ("ok", "degraded", "error") and a one-line detail, logged once when it changes."""
        if (state, detail) != (self.state, self.detail) and state != "ok":
            (self.log.error if state == "error" else self.log.warning)("%s", detail)
        self.state, self.detail = state, detail

    # -- publishing and subscribing ------------------------------------------------------------
    def _key(self, topic: str) -> str:
        """The full key of a topic of this robot (a plain string is taken as a full key already)."""
        return self.keys.key(topic) if isinstance(topic, Topic) else topic

    def publisher(self, topic: Topic | str, *, drop_if_congested: bool | None = None) -> Publisher:
        """A publisher on ``topic``; frames drop when the link is congested, other messages wait."""
        key = self._key(topic)
        if drop_if_congested is None:
            drop_if_congested = topic.frames if isinstance(topic, Topic) else False
        p = Publisher(self, key, drop_if_congested)
        self._publishers.append(p)
        return p

    def _decoder(self, mtype: type[M] | None, deliver: Callable[[M, str], None]):
        counters = self.counters

        def callback(sample):
            key = str(sample.key_expr)
            try:
                rel = self.keys.rel(key)
            except ValueError:
                rel = key
            with counters.lock:
                counters.msgs_in += 1
            counters.count("in:" + rel)
            try:
                payload = sample.payload.to_bytes()
                msg = mtype.decode(payload) if mtype is not None else payload
            except DecodeError as e:
                self.invalid(rel, str(e))
                return
            except Exception as e:  # never raise into Zenoh
                self.invalid(rel, f"{type(e).__name__}: {e}")
                return
            try:
                deliver(msg, key)
            except Exception:
                self.log.exception("handler for %s failed", rel)

        return callback

    def invalid(self, rel: str, why: str) -> None:
        """Count an invalid message on ``rel`` in health, and log it once per key (garbage cannot flood the log)."""
        c = self.counters
        with c.lock:
            c.invalid += 1
            c.invalid_by_key[rel] = c.invalid_by_key.get(rel, 0) + 1
        if rel not in self._logged_invalid:  # once per key, so garbage cannot flood the log
            self._logged_invalid.add(rel)
            self.log.warning("dropping invalid message on %s: %s", rel, why)

    def subscribe(self, topic: Topic, callback: Callable[[M], None], *, with_key: bool = False):
        """Call ``callback(msg)`` (or ``callback(msg, key)``) for each valid message on ``topic``, decoded as
        the topic's type. The callback runs on a Zenoh thread: keep it light."""
        return self._subscribe(self._key(topic), topic.type, callback, with_key)

    def subscribe_raw(self, key_expr: str, callback: Callable[[bytes, str], None]):
        """Call ``callback(payload, key)`` for every sample on a full key expression (the recorder)."""
        return self._subscribe(key_expr, None, callback, True)

    def _subscribe(self, key: str, mtype, callback, with_key: bool):
        deliver = (lambda m, k: callback(m, k)) if with_key else (lambda m, k: callback(m))
        sub = self.session.declare_subscriber(key, self._decoder(mtype, deliver))
        self._subs.append(sub)
        return sub

    def latest(self, topic: Topic) -> Latest[M]:
        """A latest-only subscription (ring of one) on ``topic``."""
        ring: Latest[M] = Latest()
        counters = self.counters

        def offer(msg, _key):
            if ring._offer(msg):
                with counters.lock:
                    counters.dropped += 1

        self._subs.append(self.session.declare_subscriber(self._key(topic), self._decoder(topic.type, offer)))
        return ring

    def queryable(self, key: str, handler: Callable[[bytes], bytes]):
        """Answer queries on ``key`` with ``handler(payload) -> reply payload``."""

        def callback(query):
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                reply = handler(payload)
                query.reply(query.key_expr, reply)
            except Exception as e:
                self.log.warning("query on %s failed: %s", key, e)
                try:
                    query.reply_err(str(e).encode())
                except Exception:
                    pass

        q = self.session.declare_queryable(key, callback)
        self._subs.append(q)
        return q

    def query(self, key: str, payload: bytes = b"", timeout: float = 1.0) -> list[bytes]:
        """Ask ``key``; the payloads of the good replies (empty if nobody answered in time)."""
        out = []
        for reply in self.session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
        return out

    def alive(self, timeout: float = 1.0) -> list[str]:
        """Names of the processes of this robot whose liveliness tokens are present."""
        names = []
        for reply in self.session.liveliness().get(self.keys.alive_all, timeout=timeout):
            if reply.ok is not None:
                names.append(self.keys.process_of(str(reply.ok.key_expr)))
        return sorted(set(names))

    # -- timing and health ---------------------------------------------------------------------
    @contextmanager
    def timed(self):
        """Time a unit of work for health's processing-time percentiles."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            ms = (time.perf_counter() - t0) * 1e3
            with self.counters.lock:
                self.counters.proc_ms.append(ms)

    def health(self, window_s: float = 1.0) -> Health:
        c = self.counters
        counts = c.take_window()
        with c.lock:
            h = Health(
                process=self.name,
                pid=os.getpid(),
                uptime_s=time.monotonic() - self.started,
                state=self.state,
                detail=self.detail[:512],
                msgs_in=c.msgs_in,
                msgs_out=c.msgs_out,
                dropped=c.dropped,
                invalid=c.invalid,
                invalid_by_key=dict(c.invalid_by_key),
                rates_hz={k: n / window_s for k, n in counts.items()},
                proc_ms_p50=percentile(c.proc_ms, 50),
                proc_ms_p99=percentile(c.proc_ms, 99),
            )
        return h

    def _health_loop(self):
        last = time.monotonic()
        while not self._stop.wait(self._health_period):
            now = time.monotonic()
            try:
                self._health_pub.put(self.health(max(now - last, 1e-3)))
            except Exception as e:  # a closing session; health must never kill the process
                self.log.debug("health publish failed: %s", e)
            last = now
