"""A user's input file (config, sweep spec, result JSON) read as UTF-8 text, or one reason why
not: missing, unreadable, too large or binary. Each loader words the error its own way."""

from pathlib import Path

MAX_INPUT_BYTES = 16 << 20
"""16 MiB, far above any config, spec or result: a larger file is not one (read no further)."""


class UnreadableInput(ValueError):
    """The file cannot be used as text; ``str()`` is the reason, one line, without the path."""


def read_text(path: str | Path) -> str:
    """The file's text (a leading byte-order mark, as some Windows editors write, dropped);
    UnreadableInput when it is missing, unreadable, a folder, larger than MAX_INPUT_BYTES or
    not UTF-8 (a binary file)."""
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_INPUT_BYTES + 1)
    except FileNotFoundError:
        raise UnreadableInput("no such file") from None
    except OSError as exc:
        raise UnreadableInput(exc.strerror or type(exc).__name__) from None
    except ValueError:  # open() refuses a path with a NUL character
        raise UnreadableInput("the path holds a NUL character") from None
    if len(data) > MAX_INPUT_BYTES:
        raise UnreadableInput(f"larger than {MAX_INPUT_BYTES >> 20} MiB")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise UnreadableInput(f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                              f"{exc.start}; a binary file?)") from None
