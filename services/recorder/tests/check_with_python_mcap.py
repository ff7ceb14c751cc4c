#!/usr/bin/env python3
"""Open egoradar recordings with the official Python `mcap` reader and print per-topic counts.

    pip install mcap zstandard lz4
    python3 tests/check_with_python_mcap.py FILE.mcap [FILE.mcap ...]

Prints one line per topic, `<topic>\t<schema>\t<count>`, after checking that each raw channel's
schema is JSON and that every message is header_size + n * element_size bytes long, as the
channel metadata says. Exits non-zero on any mismatch, so tests can call it.
"""
import json
import sys
from collections import Counter

from mcap.reader import make_reader


def check(path):
    counts = Counter()
    schema_of = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            print(f"{path}: no summary section", file=sys.stderr)
            return False
        for schema, channel, message in reader.iter_messages():
            md = channel.metadata
            if channel.message_encoding == "egoradar.raw":
                layout = json.loads(schema.data)
                hs, es = int(md["header_size"]), int(md["element_size"])
                if layout["header"]["size"] != hs or layout["element"]["size"] != es:
                    print(f"{path}: {channel.topic}: schema and metadata disagree", file=sys.stderr)
                    return False
                if len(message.data) < hs or (len(message.data) - hs) % es:
                    print(f"{path}: {channel.topic}: message of {len(message.data)} bytes", file=sys.stderr)
                    return False
            counts[channel.topic] += 1
            schema_of[channel.topic] = schema.name if schema else ""
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    stats = summary.statistics
    if stats is not None and stats.message_count != sum(counts.values()):
        print(f"{path}: statistics say {stats.message_count}, read {sum(counts.values())}", file=sys.stderr)
        return False
    print(f"# {path}: {sum(counts.values())} messages, metadata {json.dumps(metadata, sort_keys=True)}")
    for topic in sorted(counts):
        print(f"{topic}\t{schema_of[topic]}\t{counts[topic]}")
    return True


def main(paths):
    if not paths:
        print(__doc__, file=sys.stderr)
        return 2
    return 0 if all([check(p) for p in paths]) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
