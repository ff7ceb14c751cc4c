#!/usr/bin/env python3
"""Print the poses of a running egoradar pipeline, from Python, over iceoryx2 shared memory.

The Python twin of ``examples/pose_listener.rs``: it subscribes to the trajectory topic of one
sensor and prints the newest pose of every message as it arrives, woken by the topic's
iceoryx2 event service through a WaitSet (no polling). It stops once every publisher seen on
the topic (the ``odom`` trajectory of the matcher, the ``map`` one of the optimiser if it
runs) has sent its end-of-stream message, or on Ctrl-C.

    pip install iceoryx2==0.10.0
    python3 examples/pose_listener.py <domain> [sensor]

``domain`` is the pipeline's iceoryx2 domain (its ``global.prefix``, e.g. ``egrpl_``), as
given to ``egoradar launch --domain`` or printed by ``egoradar topics list``; ``sensor``
defaults to ``radar0``. The topic must exist (start the pipeline first): this script opens
it, never creates it.

What an egoradar subscriber must agree on, mirrored here from ``shared-types/src/msg.rs``
and ``services/node/src/pubsub.rs``:

* Service ``egoradar/<sensor>/trajectory``, publish-subscribe, payload a slice of
  ``PoseStamped`` with a ``TrajectoryHeader`` user header. iceoryx2 matches types by
  type name, size and alignment, so the ctypes structures below carry the Rust type names.
* An event service of the same name. Event ids: 0 = a sample was sent; 1 = a new publisher
  says hello (answer 2 once connected, so a lossless publisher knows you listen); after taking
  an end-of-stream message, answer ``16 + publisher_id % 200``, which lets that publisher exit
  at once instead of waiting out its timeout (0.5 s live, 10 s lossless).
* Header flags: bit 0 end of stream (no elements), bit 1 the content is not trustworthy.
"""

import ctypes
import math
import sys
import time

import iceoryx2 as iox2

FLAG_END_OF_STREAM = 1 << 0
FLAG_INVALID = 1 << 1
FRAME_NAMES = {0: "odom", 1: "map"}

EVENT_SAMPLE = 0
EVENT_PUBLISHER_HELLO = 1
EVENT_SUBSCRIBER_ACK = 2
EVENT_END_ACK_BASE = 16
END_ACK_IDS = 200
# The service allows 4 unread samples per subscriber; ask for all of them.
SUBSCRIBER_BUFFER = 4


class StreamHeader(ctypes.Structure):
    """Common prefix of every egoradar user header (``egoradar.StreamHeader.v2``)."""

    _fields_ = [
        ("seq", ctypes.c_uint64),  # per publisher, +1 per message; gaps are misses
        ("stamp_ns", ctypes.c_uint64),  # sensor time of the data
        ("capture_ns", ctypes.c_uint64),  # wall clock when the frame was captured
        ("flags", ctypes.c_uint32),  # FLAG_* bits
        ("count", ctypes.c_uint32),  # valid elements in the payload slice
    ]

    @staticmethod
    def type_name() -> str:
        """Type name of the Rust peer (only the outermost type's name is matched)."""
        return "egoradar.StreamHeader.v2"


class TrajectoryHeader(ctypes.Structure):
    """User header of the trajectory topic, 40 bytes."""

    _fields_ = [
        ("stream", StreamHeader),
        ("frame", ctypes.c_uint32),  # 0 = odom, 1 = map
        ("first_index", ctypes.c_uint32),  # index of the first pose in the whole trajectory
    ]

    @staticmethod
    def type_name() -> str:
        """Type name iceoryx2 compares with the Rust publisher's."""
        return "egoradar.TrajectoryHeader.v2"


class PoseStamped(ctypes.Structure):
    """A stamped planar pose (base_link in odom or map) with covariance of (x, y, yaw)."""

    _fields_ = [
        ("stamp_ns", ctypes.c_uint64),
        ("x_m", ctypes.c_double),
        ("y_m", ctypes.c_double),
        ("yaw_rad", ctypes.c_double),
        ("covariance", ctypes.c_double * 9),  # row-major 3x3
    ]

    @staticmethod
    def type_name() -> str:
        """Type name iceoryx2 compares with the Rust publisher's."""
        return "egoradar.PoseStamped.v1"


assert ctypes.sizeof(StreamHeader) == 32
assert ctypes.sizeof(TrajectoryHeader) == 40
assert ctypes.sizeof(PoseStamped) == 104


def main() -> int:
    """Subscribe, print poses until every publisher has ended; 0 on a finished stream."""
    if len(sys.argv) < 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        return 2
    domain = sys.argv[1]
    sensor = sys.argv[2] if len(sys.argv) > 2 else "radar0"
    name = f"egoradar/{sensor}/trajectory"

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    # The domain is the iceoryx2 prefix of every resource of the pipeline.
    config = iox2.config.global_config()
    config.global_cfg.prefix = iox2.FileName.new(domain)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new("pose_listener_py"))
        .config(config)
        .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
        .create(iox2.ServiceType.Ipc)
    )

    service_name = iox2.ServiceName.new(name)
    try:
        service = (
            node.service_builder(service_name)
            .publish_subscribe(iox2.Slice[PoseStamped])
            .user_header(TrajectoryHeader)
            .open()
        )
        event = node.service_builder(service_name).event().open()
    except (iox2.PublishSubscribeOpenError, iox2.EventOpenError) as e:
        print(f"cannot open {name} in domain {domain}: {e!r} (is the pipeline running?)")
        return 1

    subscriber = service.subscriber_builder().buffer_size(SUBSCRIBER_BUFFER).create()
    listener = event.listener_builder().create()
    notifier = event.notifier_builder().create()
    # Connect to the publishers that already exist.
    subscriber.has_samples()

    waitset = iox2.WaitSetBuilder.new().create(iox2.ServiceType.Ipc)
    guard = waitset.attach_notification(listener)

    ended = {}  # publisher id -> has it sent its end of stream?
    next_seq = {}  # publisher id -> next expected sequence number
    missed = 0
    timeout = iox2.Duration.from_secs(1)
    print(f"listening on {name} in domain {domain}")
    while not ended or not all(ended.values()):
        _, result = waitset.wait_and_process_with_timeout(timeout)
        if result in (
            iox2.WaitSetRunResult.TerminationRequest,
            iox2.WaitSetRunResult.Interrupt,
        ):
            print("interrupted")
            return 130

        # Consume the wake-ups (else the WaitSet fires again at once); the samples are the
        # truth. A hello asks us to open our side of the new publisher's connection.
        if any(e.id.as_value == EVENT_PUBLISHER_HELLO for e in listener.try_wait()):
            subscriber.has_samples()
            notifier.notify_with_custom_event_id(iox2.EventId.new(EVENT_SUBSCRIBER_ACK))

        while True:
            sample = subscriber.receive()
            if sample is None:
                break
            header = sample.user_header().contents
            stream = header.stream
            origin = sample.header.publisher_id.value
            expected = next_seq.get(origin, stream.seq)
            missed += max(0, stream.seq - expected)
            next_seq[origin] = stream.seq + 1
            ended.setdefault(origin, False)

            frame = FRAME_NAMES.get(header.frame, str(header.frame))
            poses = sample.payload()
            count = min(stream.count, poses.len())
            if count > 0:
                # The message holds the trajectory so far (or a window of it, from pose
                # `first_index`); a controller wants the newest pose.
                last = poses[count - 1]
                note = " INVALID" if stream.flags & FLAG_INVALID else ""
                # How old the pose is: now minus when its radar frame was captured.
                age_ms = (time.time_ns() - stream.capture_ns) * 1e-6 if stream.capture_ns else math.nan
                print(
                    f"{frame:4} seq={stream.seq:<4} poses={header.first_index + count:<4} "
                    f"t={last.stamp_ns * 1e-9:.3f} x={last.x_m:.3f} y={last.y_m:.3f} "
                    f"yaw={math.degrees(last.yaw_rad):.2f}deg "
                    f"sigma_x={math.sqrt(max(last.covariance[0], 0.0)):.3f} age={age_ms:.1f}ms{note}",
                    flush=True,
                )
            end = bool(stream.flags & FLAG_END_OF_STREAM)
            # Release the sample before acknowledging: the publisher may exit on the ack.
            # (The ctypes views above point into shared memory; do not use them after this.)
            del poses, header, stream
            sample.delete()
            if end:
                ended[origin] = True
                print(f"{frame:4} end of stream", flush=True)
                notifier.notify_with_custom_event_id(
                    iox2.EventId.new(EVENT_END_ACK_BASE + origin % END_ACK_IDS)
                )

    print(f"all publishers ended; {missed} messages missed")
    guard.delete()
    return 0


if __name__ == "__main__":
    sys.exit(main())
