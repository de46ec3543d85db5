#!/usr/bin/env python3
"""A grassd subscriber in Python: ctypes mirrors of grassd::msg and the iceoryx2 PyPI package.

    pip install iceoryx2==0.10.0        # the same version as the Rust crate
    python3 examples/python_subscriber.py --prefix grassd --cameras front --count 100

It follows `<prefix>/freespace` and `<prefix>/<camera>/mask`, prints one line per second and
service (for the freespace, what a controller may take from the latest sample at the time of
the line, by the rules of examples/controller.rs: no free range from a sample captured longer
ago than --deadline-ms or with a bin that was not seen, and the near limit with the range), and
with `--dump FILE` writes one JSON line per sample in the format of
`grassd::publish::dump` (the same fields and FNV-1a checksums `grassd listen --dump` writes), so
tests can compare what Python decoded with what Rust decoded for the same sequence numbers.

iceoryx2 matches a payload by type name, size and alignment only, never by field layout, so
this file checks its own offsets against the layout pinned in `src/msg/mod.rs`
(`layout_is_pinned`) before it connects. Exit codes: 0 done, 1 runtime failure (e.g. the
count was not reached within --timeout), 3 layout mismatch with this mirror, 4 a message of
an unknown format version, 5 the service could not be opened (wrong types = another grassd
format, or permissions: run as the same user as grassd).
"""

import argparse
import ctypes
import json
import math
import sys
import time

import iceoryx2 as iox2

FORMAT_VERSION = 1
MAX_CELLS = 8192
MAX_BINS = 1440
CAMERA_ID_LEN = 32

FLAG_DEGRADED, FLAG_STALE, FLAG_CAMERA_DOWN, FLAG_STOPPING = 1, 2, 4, 8
KIND_UNKNOWN, KIND_OBSTACLE, KIND_VIEW_LIMIT = 0, 1, 2


class Header(ctypes.Structure):
    """grassd::msg::Header (56 bytes, align 8)."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("capture_monotonic_ns", ctypes.c_uint64),
        ("capture_realtime_ns", ctypes.c_uint64),
        ("publish_monotonic_ns", ctypes.c_uint64),
        ("publish_realtime_ns", ctypes.c_uint64),
        ("camera_mask", ctypes.c_uint32),
        ("camera_index", ctypes.c_uint32),
    ]


class Mask(ctypes.Structure):
    """grassd::msg::Mask: per-camera grass mask, service `<prefix>/<camera>/mask`."""

    _fields_ = [
        ("header", Header),
        ("camera_id", ctypes.c_uint8 * CAMERA_ID_LEN),
        ("image_width", ctypes.c_uint32),
        ("image_height", ctypes.c_uint32),
        ("block", ctypes.c_uint32),
        ("stride", ctypes.c_uint32),
        ("cols", ctypes.c_uint32),
        ("rows", ctypes.c_uint32),
        ("vote_threshold", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("votes", ctypes.c_uint8 * MAX_CELLS),
        ("grass", ctypes.c_uint8 * MAX_CELLS),
    ]

    @staticmethod
    def type_name() -> str:
        return "grassd::msg::Mask"


class Freespace(ctypes.Structure):
    """grassd::msg::Freespace: fused 360° polar freespace, service `<prefix>/freespace`."""

    _fields_ = [
        ("header", Header),
        ("angle_min", ctypes.c_float),
        ("angle_increment", ctypes.c_float),
        ("bin_count", ctypes.c_uint32),
        ("camera_count", ctypes.c_uint32),
        ("ranges", ctypes.c_float * MAX_BINS),
        ("near_limits", ctypes.c_float * MAX_BINS),
        ("kinds", ctypes.c_uint8 * MAX_BINS),
    ]

    @staticmethod
    def type_name() -> str:
        return "grassd::msg::Freespace"


class FrameHeader(ctypes.Structure):
    """grassd::msg::FrameHeader: user header of `<prefix>/<camera>/frame` ([u8] payload)."""

    _fields_ = [
        ("header", Header),
        ("camera_id", ctypes.c_uint8 * CAMERA_ID_LEN),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("stride", ctypes.c_uint32),
        ("format", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "grassd::msg::FrameHeader"


# (size, alignment, {field: offset}) exactly as src/msg/mod.rs `layout_is_pinned`.
EXPECTED_LAYOUT = {
    Header: (56, 8, {"version": 0, "flags": 4, "sequence": 8, "capture_monotonic_ns": 16,
                     "capture_realtime_ns": 24, "publish_monotonic_ns": 32,
                     "publish_realtime_ns": 40, "camera_mask": 48, "camera_index": 52}),
    Mask: (16504, 8, {"header": 0, "camera_id": 56, "image_width": 88, "image_height": 92,
                      "block": 96, "stride": 100, "cols": 104, "rows": 108,
                      "vote_threshold": 112, "reserved": 116, "votes": 120,
                      "grass": 120 + MAX_CELLS}),
    Freespace: (13032, 8, {"header": 0, "angle_min": 56, "angle_increment": 60,
                           "bin_count": 64, "camera_count": 68, "ranges": 72,
                           "near_limits": 72 + 4 * MAX_BINS, "kinds": 72 + 8 * MAX_BINS}),
    FrameHeader: (104, 8, {"header": 0, "camera_id": 56, "width": 88, "height": 92,
                           "stride": 96, "format": 100}),
}


def layout_errors():
    """Differences between the ctypes mirrors and the pinned Rust layout."""
    errors = []
    for cls, (size, align, offsets) in EXPECTED_LAYOUT.items():
        if ctypes.sizeof(cls) != size or ctypes.alignment(cls) != align:
            errors.append(f"{cls.__name__}: size {ctypes.sizeof(cls)} align "
                          f"{ctypes.alignment(cls)}, Rust has {size}/{align}")
        for field, off in offsets.items():
            got = getattr(cls, field).offset
            if got != off:
                errors.append(f"{cls.__name__}.{field}: offset {got}, Rust has {off}")
    return errors


def fnv1a64(data: bytes) -> str:
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"


def camera_id(raw) -> str:
    b = bytes(raw)
    end = b.find(b"\0")
    b = b if end < 0 else b[:end]
    try:
        return b.decode("utf-8")
    except UnicodeDecodeError:
        return ""


def header_fields(h: Header) -> dict:
    return {name: getattr(h, name) for name, _ in Header._fields_}


def array_bytes(arr, n: int, elem_size: int) -> bytes:
    return ctypes.string_at(ctypes.addressof(arr), n * elem_size)


def mask_record(service: str, m: Mask, rx_ns: int) -> dict:
    n = min(m.cols * m.rows, MAX_CELLS)
    grass = array_bytes(m.grass, n, 1)
    rec = {"service": service, "type": "mask"}
    rec.update(header_fields(m.header))
    rec.update({
        "camera_id": camera_id(m.camera_id),
        "image_width": m.image_width, "image_height": m.image_height,
        "block": m.block, "stride": m.stride, "cols": m.cols, "rows": m.rows,
        "vote_threshold": m.vote_threshold,
        "votes_fnv": fnv1a64(array_bytes(m.votes, n, 1)),
        "grass_fnv": fnv1a64(grass),
        "grass_cells": sum(1 for g in grass if g != 0),
        "receive_monotonic_ns": rx_ns,
    })
    return rec


def freespace_record(service: str, f: Freespace, rx_ns: int) -> dict:
    n = min(f.bin_count, MAX_BINS)
    kinds = array_bytes(f.kinds, n, 1)
    rec = {"service": service, "type": "freespace"}
    rec.update(header_fields(f.header))
    rec.update({
        # ctypes widens the f32 to a Python float exactly as Rust's f32 -> f64 does.
        "angle_min": f.angle_min, "angle_increment": f.angle_increment,
        "bin_count": f.bin_count, "camera_count": f.camera_count,
        "ranges_fnv": fnv1a64(array_bytes(f.ranges, n, 4)),  # little-endian f32 bits
        "near_limits_fnv": fnv1a64(array_bytes(f.near_limits, n, 4)),
        "kinds_fnv": fnv1a64(kinds),
        "obstacle_bins": sum(1 for k in kinds if k == KIND_OBSTACLE),
        "unknown_bins": sum(1 for k in kinds if k == KIND_UNKNOWN),
        "receive_monotonic_ns": rx_ns,
    })
    return rec


class FreeView:
    """What a controller keeps of one freespace: a copy, since the sample's memory goes back to
    the publisher once it is released."""

    def __init__(self, f: Freespace):
        n = min(f.bin_count, MAX_BINS)
        self.capture_ns = f.header.capture_monotonic_ns
        self.flags = f.header.flags
        self.ranges = f.ranges[:n]
        self.near_limits = f.near_limits[:n]
        self.kinds = f.kinds[:n]


def is_seen(kind: int) -> bool:
    """Only OBSTACLE and VIEW_LIMIT bins were seen; UNKNOWN, or a kind this mirror does not
    define (a corrupt sample), is not free."""
    return kind in (KIND_OBSTACLE, KIND_VIEW_LIMIT)


def free_summary(v: FreeView, now_ns: int, deadline_ms: int) -> str:
    """What a controller may take from its latest freespace at `now_ns`, by the rules of
    examples/controller.rs: nothing when it is not fresh now (never captured, captured in the
    future, or longer ago than the deadline: the daemon may be stuck, behind, gone or its
    cameras down) or when it is the stopping daemon's last message;
    "?" when any bin was not seen (a bearing that was not seen is not free); else the nearest
    range, with the farthest near limit (nearer than that the rig does not see: what is there
    was seen on the way in). Judged again at every use: a sample fresh when it arrived is not
    fresh a second later."""
    if v.capture_ns == 0:
        return "none: nothing captured yet"
    if now_ns < v.capture_ns:
        # grassd never stamps a capture time ahead of the clock: a broken clock or sample.
        return "none: captured in the future"
    if v.flags & FLAG_STOPPING:
        # The daemon's last message: nothing will update it, so nothing is free from now on.
        return "none: grassd is stopping"
    age_ms = (now_ns - v.capture_ns) / 1e6
    if age_ms > deadline_ms:
        return f"none: captured {age_ms:.0f} ms ago, past the {deadline_ms} ms deadline"
    fresh = f"captured {age_ms:.0f} ms ago, flags {v.flags:#x}"
    n = len(v.ranges)
    unknown = sum(1 for k, r in zip(v.kinds, v.ranges) if not is_seen(k) or not math.isfinite(r))
    if n == 0 or unknown:
        return f"? ({unknown} of {n} bins unknown), {fresh}"
    nearest = min(v.ranges)
    # A near limit that is not a number: the whole bin counts as unseen.
    blind = max(near if math.isfinite(near) else r for near, r in zip(v.near_limits, v.ranges))
    return f"{nearest:.2f} m (unseen nearer than {blind:.2f} m), {fresh}"


class Follow:
    def __init__(self, name: str, payload):
        self.name, self.payload = name, payload
        self.subscriber = None
        self.service = None
        self.count = 0
        self.interval_count = 0
        self.last_seq = None
        self.gaps = 0
        self.last_rx = None
        self.silent = False
        self.last_free = None
        self.dead_seen = set()
        self.alive_seen = {}

    def check_dead(self):
        """Says when a node attached to the service died (SIGKILL, a crash: iceoryx2 sees the
        process's lock released), and removes its stale resources so a restarted grassd can
        publish again; the freespace from it then ages into `free none`. Another process may
        remove them first (iceoryx2 cleans up dead nodes when nodes are created): a node seen
        alive that is no longer listed at all is said `gone:`."""
        if self.service is None:
            return
        alive = {}
        for state in self.service.nodes:
            view = state._0
            key = str(view.id)
            if isinstance(state, iox2.NodeState.Alive):
                alive[key] = view
                continue
            if not isinstance(state, iox2.NodeState.Dead) or key in self.dead_seen:
                continue
            self.dead_seen.add(key)
            details = view.details
            who = (f" ({details.name.as_str()}, pid {details.process_id})"
                   if details is not None else "")
            print(f"dead: {self.name} a node attached to it died{who}", flush=True)
            try:
                view.try_remove_stale_resources()
            except Exception as e:  # noqa: BLE001 - cleanup is best effort; say why
                print(f"dead: {self.name} could not remove its stale resources: {e}",
                      file=sys.stderr)
        for key in self.alive_seen.keys() - alive.keys() - self.dead_seen:
            print(f"gone: {self.name} a node attached to it is gone (it died or left)",
                  flush=True)
        self.alive_seen = alive

    def connect(self, node) -> bool:
        if self.subscriber is not None:
            return True
        try:
            self.service = (node.service_builder(iox2.ServiceName.new(self.name))
                            .publish_subscribe(self.payload).open())
        except iox2.PublishSubscribeOpenError as e:
            # Not there yet, or being created or removed right now (a daemon starting or
            # stopping beside this one): look again.
            if any(not_yet in str(e) for not_yet in
                   ("DoesNotExist", "MarkedForDestruction", "HangsInCreation", "Interrupt")):
                return False
            print(f"error: cannot open {self.name}: {e} (IncompatibleTypes: another grassd "
                  "message format; InsufficientPermissions: run as the same user as grassd)",
                  file=sys.stderr)
            sys.exit(5)
        self.subscriber = self.service.subscriber_builder().create()
        print(f"connected: {self.name}", flush=True)
        return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", default="grassd")
    ap.add_argument("--cameras", default="", help="comma-separated camera ids (masks)")
    ap.add_argument("--count", type=int, default=0,
                    help="stop once every service delivered this many samples")
    ap.add_argument("--timeout", type=float, default=0.0,
                    help="give up after this many seconds (0: run until interrupted)")
    ap.add_argument("--silent-ms", type=int, default=500,
                    help="report a service silent after this long without a sample")
    ap.add_argument("--deadline-ms", type=int, default=200,
                    help="a freespace captured longer ago than this gives no free range")
    ap.add_argument("--dump", help="write one JSON line per sample to this file")
    args = ap.parse_args()

    errors = layout_errors()
    if errors:
        print("error: ctypes mirror does not match grassd::msg:\n  " + "\n  ".join(errors),
              file=sys.stderr)
        return 3

    node = (iox2.NodeBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc))
    follows = [Follow(f"{args.prefix}/freespace", Freespace)]
    for cam in filter(None, args.cameras.split(",")):
        follows.append(Follow(f"{args.prefix}/{cam}/mask", Mask))

    dump = open(args.dump, "w", encoding="utf-8") if args.dump else None
    start = time.monotonic()
    last_report = start
    last_liveness = start
    try:
        while True:
            got = False
            for fo in follows:
                if not fo.connect(node):
                    continue
                while True:
                    sample = fo.subscriber.receive()
                    if sample is None:
                        break
                    got = True
                    rx_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
                    msg = sample.payload().contents
                    h = msg.header
                    if h.version != FORMAT_VERSION:
                        print(f"error: {fo.name}: message format version {h.version}, this "
                              f"mirror knows {FORMAT_VERSION}", file=sys.stderr)
                        return 4
                    if fo.last_seq is not None and h.sequence > fo.last_seq + 1:
                        fo.gaps += h.sequence - fo.last_seq - 1
                    elif fo.last_seq is not None and h.sequence <= fo.last_seq:
                        # The numbering started over: a new publisher, not a gap.
                        print(f"restart: {fo.name} sequence {fo.last_seq} -> {h.sequence}",
                              flush=True)
                    fo.last_seq = h.sequence
                    if h.flags & FLAG_STOPPING:
                        print(f"stopping: {fo.name} (grassd's last message)", flush=True)
                    if fo.silent:
                        print(f"back: {fo.name}", flush=True)
                        fo.silent = False
                    fo.last_rx = time.monotonic()
                    fo.count += 1
                    fo.interval_count += 1
                    if dump is not None:
                        rec = (mask_record(fo.name, msg, rx_ns) if fo.payload is Mask
                               else freespace_record(fo.name, msg, rx_ns))
                        dump.write(json.dumps(rec, sort_keys=True) + "\n")
                    if fo.payload is Freespace:
                        # Kept, and judged when used: a controller judges freshness by
                        # capture time (the same CLOCK_MONOTONIC as here), not by arrival.
                        fo.last_free = FreeView(msg)
                    sample.delete()
            now = time.monotonic()
            for fo in follows:
                if (fo.last_rx is not None and not fo.silent
                        and now - fo.last_rx > args.silent_ms / 1000):
                    fo.silent = True
                    print(f"silent: {fo.name} no sample for {args.silent_ms} ms", flush=True)
            if now - last_liveness >= 0.2:
                last_liveness = now
                for fo in follows:
                    fo.check_dead()
            if now - last_report >= 1.0:
                for fo in follows:
                    extra = ""
                    if fo.last_free is not None:
                        now_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
                        extra = f"  free {free_summary(fo.last_free, now_ns, args.deadline_ms)}"
                    elif fo.payload is Freespace:
                        extra = "  free none: no freespace yet"
                    print(f"{fo.name}  {fo.interval_count / (now - last_report):.1f} Hz  "
                          f"gaps {fo.gaps}{extra}", flush=True)
                    fo.interval_count = 0
                last_report = now
            if args.count and all(fo.count >= args.count for fo in follows):
                break
            if args.timeout and now - start > args.timeout:
                if not args.count:
                    break
                print(f"error: no {args.count} samples on every service within "
                      f"{args.timeout} s", file=sys.stderr)
                return 1
            if not got:
                time.sleep(0.0002)
    except KeyboardInterrupt:
        pass
    finally:
        if dump is not None:
            dump.close()
    for fo in follows:
        print(f"summary: {fo.name} received {fo.count} gaps {fo.gaps}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
