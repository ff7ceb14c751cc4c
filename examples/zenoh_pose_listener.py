#!/usr/bin/env python3
"""Print the poses of a running egoradar pipeline, from another process or machine, over Zenoh.

The network twin of ``examples/pose_listener.py``: the pipeline's bridge (``service =
"bridge"`` in the launch file, off by default) puts every trajectory message on the Zenoh key
``egoradar/<sensor>/trajectory``; this script subscribes to it, checks that the message's layout
is the one mirrored below, decodes the header and the poses, and prints the newest pose of each
message. It stops after the pipeline's end of stream (or ``--timeout`` seconds, or Ctrl-C).

    pip install eclipse-zenoh==1.10.2
    egoradar launch launch/wheelchair-1kmh.toml --set bridge.enabled=true
    python3 examples/zenoh_pose_listener.py [--connect tcp/127.0.0.1:7447] [--sensor radar0]
                                            [--tum poses.tum] [--timeout 60]

``--tum FILE`` also writes the poses received (of ``--frame``, default ``odom``) as a TUM file
in the format of the run's ``trajectory.tum``.

What a Zenoh subscriber must agree on, mirrored here from ``services/bridge/src/lib.rs`` and
``shared-types/src/msg.rs``:

* Key ``egoradar/<sensor>/<topic>``; payload the message's exact bytes: the ``repr(C)`` header,
  then ``count`` elements, little endian.
* Encoding ``application/octet-stream;<header type>;<element type>``, e.g.
  ``egoradar.TrajectoryHeader.v2;egoradar.PoseStamped.v1``: the version changes when a layout
  does. This script refuses any other.
* Attachment ``header=...;header_size=40;element=...;element_size=104;count=N;byte_order=little``.
* Header flags: bit 0 end of stream (no elements), bit 1 the content is not trustworthy,
  bit 6 frames before this one are missing. The trajectory may have two publishers (the
  matcher's ``odom`` poses, the optimiser's ``map`` ones), so after an end of stream the
  script waits ``--linger`` seconds of quiet (or ``--ends`` ends) before it stops.
"""

import argparse
import json
import math
import queue
import struct
import sys
import time

import zenoh

FLAG_END_OF_STREAM = 1 << 0
FLAG_INVALID = 1 << 1
FLAG_GAP = 1 << 6
FRAME_NAMES = {0: "odom", 1: "map"}

# The layout this script decodes (shared-types/src/msg.rs). The bridge names the layout of
# every message it sends; any other name is refused, never guessed at.
HEADER_TYPE = "egoradar.TrajectoryHeader.v2"
ELEMENT_TYPE = "egoradar.PoseStamped.v1"
# StreamHeader (seq, stamp_ns, capture_ns, flags, count), then frame and first_index.
TRAJECTORY_HEADER = struct.Struct("<QQQIIII")
# stamp_ns, x_m, y_m, yaw_rad, covariance (row-major 3x3 of x, y, yaw).
POSE_STAMPED = struct.Struct("<Qddd9d")
assert TRAJECTORY_HEADER.size == 40 and POSE_STAMPED.size == 104


class LayoutError(Exception):
    """A message whose layout is not the one this script mirrors."""


def parse_attachment(raw: bytes) -> dict:
    """``key=value;key=value`` to a dict (values as text)."""
    fields = {}
    for part in raw.decode("utf-8").split(";"):
        if part:
            key, sep, value = part.partition("=")
            if not sep:
                raise LayoutError(f"attachment part {part!r} is not key=value")
            fields[key.strip()] = value.strip()
    return fields


def decode(encoding: str, attachment, payload: bytes):
    """(header fields, [pose tuples]) of one trajectory message; LayoutError if it is not ours."""
    parts = encoding.split(";")
    if len(parts) != 3 or parts[0] != "application/octet-stream":
        raise LayoutError(f"encoding {encoding!r} is not an egoradar message")
    if (parts[1], parts[2]) != (HEADER_TYPE, ELEMENT_TYPE):
        raise LayoutError(
            f"the bridge sends {parts[1]} + {parts[2]}, this script decodes "
            f"{HEADER_TYPE} + {ELEMENT_TYPE}: update its mirror of shared-types/src/msg.rs"
        )
    if attachment is None:
        raise LayoutError("no attachment: cannot frame the payload")
    framing = parse_attachment(attachment)
    expected = {
        "header": HEADER_TYPE,
        "header_size": str(TRAJECTORY_HEADER.size),
        "element": ELEMENT_TYPE,
        "element_size": str(POSE_STAMPED.size),
        "byte_order": "little",
    }
    for key, want in expected.items():
        if framing.get(key) != want:
            raise LayoutError(f"attachment {key}={framing.get(key)!r}, expected {want!r}")
    count = int(framing["count"])
    if len(payload) != TRAJECTORY_HEADER.size + count * POSE_STAMPED.size:
        raise LayoutError(f"{len(payload)} bytes do not hold a header and {count} poses")
    seq, stamp_ns, capture_ns, flags, _, frame, first_index = TRAJECTORY_HEADER.unpack_from(
        payload, 0
    )
    header = {
        "seq": seq,
        "stamp_ns": stamp_ns,
        "capture_ns": capture_ns,
        "flags": flags,
        "frame": frame,
        "first_index": first_index,
    }
    poses = []
    for i in range(count):
        v = POSE_STAMPED.unpack_from(payload, TRAJECTORY_HEADER.size + i * POSE_STAMPED.size)
        poses.append({"stamp_ns": v[0], "x": v[1], "y": v[2], "yaw": v[3], "cov": v[4:]})
    return header, poses


def tum_line(p: dict) -> str:
    """One line as egoradar writes trajectory.tum (shared-types/src/frames.rs)."""
    s, ns = divmod(p["stamp_ns"], 1_000_000_000)
    qz, qw = math.sin(0.5 * p["yaw"]), math.cos(0.5 * p["yaw"])
    return f"{s}.{ns:09d} {p['x']:.6f} {p['y']:.6f} {0.0:.6f} 0 0 {qz:.9f} {qw:.9f}\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the bridge's endpoint")
    ap.add_argument("--sensor", default="radar0")
    ap.add_argument("--tum", help="write the poses of --frame received to this TUM file")
    ap.add_argument("--frame", default="odom", choices=sorted(FRAME_NAMES.values()))
    ap.add_argument("--timeout", type=float, help="stop after this many seconds")
    ap.add_argument("--ends", type=int, default=2, help="stop after this many ends of stream")
    ap.add_argument("--linger", type=float, default=2.0, help="quiet seconds after an end")
    ap.add_argument("--quiet", action="store_true", help="print only the summary")
    args = ap.parse_args()

    key = f"egoradar/{args.sensor}/trajectory"
    conf = zenoh.Config()
    # A peer that connects to the bridge only: no listening, no multicast scouting.
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")

    inbox = queue.Queue()

    def on_sample(sample):
        # Copy out of Zenoh's buffers here; decoding happens on the main thread.
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        inbox.put((str(sample.encoding), attachment, sample.payload.to_bytes()))

    poses_by_index = {}  # (frame, index) -> pose
    received = missed = ends = 0
    next_seq = {}  # frame -> next expected sequence number
    start = time.monotonic()
    last_end = None
    with zenoh.open(conf) as session:
        subscriber = session.declare_subscriber(key, on_sample)
        print(f"listening on {key} via {args.connect}", flush=True)
        while True:
            now = time.monotonic()
            if args.timeout is not None and now - start >= args.timeout:
                print(f"timeout after {args.timeout} s", flush=True)
                break
            if ends >= args.ends:
                break
            if last_end is not None and now - last_end >= args.linger:
                break
            try:
                encoding, attachment, payload = inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                header, poses = decode(encoding, attachment, payload)
            except LayoutError as e:
                print(f"refused: {e}", file=sys.stderr, flush=True)
                return 3
            received += 1
            if last_end is not None:
                last_end = time.monotonic()
            if header["flags"] & FLAG_END_OF_STREAM:
                ends += 1
                last_end = time.monotonic()
                print("end of stream", flush=True)
                continue
            # One publisher per frame; gaps in its sequence numbers are messages missed.
            frame = FRAME_NAMES.get(header["frame"], str(header["frame"]))
            expected = next_seq.get(frame, header["seq"])
            missed += max(0, header["seq"] - expected)
            next_seq[frame] = header["seq"] + 1
            for i, p in enumerate(poses):
                poses_by_index[(frame, header["first_index"] + i)] = p
            if poses and not args.quiet:
                last = poses[-1]
                notes = "".join(
                    note
                    for bit, note in ((FLAG_INVALID, " INVALID"), (FLAG_GAP, " GAP"))
                    if header["flags"] & bit
                )
                print(
                    f"{frame:4} seq={header['seq']:<4} pose={header['first_index'] + len(poses) - 1:<4} "
                    f"t={last['stamp_ns'] * 1e-9:.3f} x={last['x']:.3f} y={last['y']:.3f} "
                    f"yaw={math.degrees(last['yaw']):.2f}deg "
                    f"sigma_x={math.sqrt(max(last['cov'][0], 0.0)):.3f}{notes}",
                    flush=True,
                )
        subscriber.undeclare()

    mine = [p for (frame, _), p in sorted(poses_by_index.items()) if frame == args.frame]
    if args.tum:
        with open(args.tum, "w") as f:
            f.write(f"# pose of base_link in {args.frame} (REP 105), rotation about z only\n")
            f.write("# timestamp tx ty tz qx qy qz qw\n")
            f.writelines(tum_line(p) for p in mine)
    print(
        f"received {received} messages, {len(mine)} {args.frame} poses, "
        f"{ends} ends of stream, {missed} messages missed",
        flush=True,
    )
    # Nothing at all is a failure (wrong endpoint, no bridge): say so in the exit status.
    return 0 if received > 0 else 1


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
