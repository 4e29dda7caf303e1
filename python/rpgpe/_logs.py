"""The Python worker's log lines, as the C++ daemons write theirs (daemon/daemon.cc).

Text: "TIME LEVEL rpgpe.worker: MESSAGE" with the message made safe for one line: printable
ASCII kept, every other character (newlines, ANSI escapes, other control characters) written as
an escape (\\n, \\x1b, \\u2028), so an environment's exception text cannot forge a log line.
JSON: one object per line, {"time", "level", "daemon", "pid", "message"}, the fields of the C++
daemons' --log-format json, escaped by json.dumps.
"""

from __future__ import annotations

import datetime
import json
import logging
import os

_MAX_MESSAGE = 4096  # characters of a message kept (then "...")


def sanitize(text: str, max_length: int = _MAX_MESSAGE) -> str:
    """`text` on one line: printable ASCII kept, anything else escaped; at most
    `max_length` characters of it (then "...")."""
    if len(text) > max_length:
        text = text[:max_length] + "..."
    out = []
    for ch in text:
        code = ord(ch)
        if 0x20 <= code < 0x7f and ch != "\\":
            out.append(ch)
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\r":
            out.append("\\r")
        elif ch == "\t":
            out.append("\\t")
        elif code < 0x100:
            out.append(f"\\x{code:02x}")
        else:
            out.append(f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}")
    return "".join(out)


def _message(record: logging.LogRecord) -> str:
    message = record.getMessage()
    if record.exc_info:
        message += "\n" + logging.Formatter().formatException(record.exc_info)
    return message


def _time(record: logging.LogRecord) -> datetime.datetime:
    return datetime.datetime.fromtimestamp(record.created).astimezone()


class TextFormatter(logging.Formatter):
    """TIME LEVEL DAEMON: MESSAGE, the message sanitized (one line, whatever it held)."""

    def __init__(self, daemon: str = "rpgpe.worker") -> None:
        super().__init__()
        self.daemon = daemon

    def format(self, record: logging.LogRecord) -> str:
        when = _time(record).strftime("%Y-%m-%dT%H:%M:%S.") + f"{int(record.msecs):03d}"
        return f"{when} {record.levelname.lower()} {self.daemon}: {sanitize(_message(record))}"


class JsonFormatter(logging.Formatter):
    """One JSON object per line, the C++ daemons' fields."""

    def __init__(self, daemon: str = "rpgpe.worker") -> None:
        super().__init__()
        self.daemon = daemon

    def format(self, record: logging.LogRecord) -> str:
        when = _time(record)
        stamp = when.strftime("%Y-%m-%dT%H:%M:%S.") + f"{int(record.msecs):03d}" + \
            when.strftime("%z")
        message = _message(record)
        if len(message) > _MAX_MESSAGE:
            message = message[:_MAX_MESSAGE] + "..."
        return json.dumps({"time": stamp, "level": record.levelname.lower(),
                           "daemon": self.daemon, "pid": os.getpid(), "message": message},
                          ensure_ascii=True)


def set_up(log_format: str = "text", level: int = logging.INFO) -> None:
    """The root logger writes to stderr in `log_format` ("text" or "json")."""
    handler = logging.StreamHandler()
    handler.setFormatter(JsonFormatter() if log_format == "json" else TextFormatter())
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)
