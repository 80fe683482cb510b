#!/usr/bin/env python3
"""Read an MCAP file with the PyPI `mcap` package and summarise it as JSON.

Usage: mcap_check.py FILE

An independent reader of the files twip-monitor writes (its Rust writer is
the `mcap` crate): prints one JSON object to stdout,

    {"channels": {TOPIC: {"schema": NAME, "encoding": MESSAGE_ENCODING,
                          "count": N, "first_log_time": NS, "last_log_time": NS}},
     "messages": TOTAL}

with counts and log times taken from the messages themselves (first/last are
null for a channel without messages). Chunk CRCs are checked, and so are the
summary's statistics against the messages read.

Exit codes: 0 on success; 2, with a message on stderr, if the file cannot be
read, is not an MCAP file, lacks its footer or summary (an unfinished
recording: `mcap recover` rebuilds them), or its statistics disagree with its
messages. Needs `pip install mcap`.
"""

import json
import sys

MAGIC = b"\x89MCAP0\r\n"


def fail(message):
    print(f"mcap_check: {message}", file=sys.stderr)
    sys.exit(2)


def summarise(path, make_reader):
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        f.seek(0, 2)
        size = f.tell()
        if head != MAGIC:
            fail(f"{path}: not an MCAP file (no magic at its start)")
        f.seek(max(0, size - len(MAGIC)))
        if size < 2 * len(MAGIC) or f.read() != MAGIC:
            fail(f"{path}: no footer: the file ends without the MCAP end magic (an unfinished recording?)")
        f.seek(0)
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            fail(f"{path}: the file has no summary section")

        channels = {}
        by_id = {}
        for cid in sorted(summary.channels):
            channel = summary.channels[cid]
            if channel.topic in channels:
                fail(f"{path}: topic {channel.topic!r} is on more than one channel")
            schema = summary.schemas.get(channel.schema_id)
            entry = {
                "schema": schema.name if schema is not None else None,
                "encoding": channel.message_encoding,
                "count": 0,
                "first_log_time": None,
                "last_log_time": None,
            }
            channels[channel.topic] = entry
            by_id[cid] = entry

        total = 0
        counts_by_id = {}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            entry = by_id.get(channel.id)
            if entry is None:
                fail(f"{path}: message on channel {channel.id}, which the summary does not list")
            entry["count"] += 1
            t = message.log_time
            if entry["first_log_time"] is None or t < entry["first_log_time"]:
                entry["first_log_time"] = t
            if entry["last_log_time"] is None or t > entry["last_log_time"]:
                entry["last_log_time"] = t
            counts_by_id[channel.id] = counts_by_id.get(channel.id, 0) + 1
            total += 1

        stats = summary.statistics
        if stats is not None:
            if stats.message_count != total:
                fail(f"{path}: statistics count {stats.message_count} messages, the file holds {total}")
            listed = {k: v for k, v in stats.channel_message_counts.items() if v}
            if listed != counts_by_id:
                fail(f"{path}: per-channel statistics {listed} disagree with the messages read {counts_by_id}")
        return {"channels": channels, "messages": total}


def main(argv):
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    path = argv[1]
    try:
        from mcap.reader import make_reader
    except ImportError as e:
        fail(f"the Python package 'mcap' is not installed (pip install mcap): {e}")
    try:
        result = summarise(path, make_reader)
    except SystemExit:
        raise
    except Exception as e:  # any failure of the reader means the file cannot be read
        fail(f"{path}: cannot read MCAP file: {type(e).__name__}: {e}")
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
