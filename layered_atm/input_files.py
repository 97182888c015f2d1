"""Reading user files safely: YAML without aliases, text with clear errors.

Every file a user hands the toolkit (network YAML, training config) is read through
:func:`read_text` and parsed with :func:`load_yaml`:

* :func:`read_text` turns a missing file, a directory, a file without read permission,
  a file over ``MAX_FILE_BYTES`` or one that is not UTF-8 into one
  :class:`~layered_atm.validation.ConfigError` that names the input (``--config``,
  ``network``) and the path;
* :func:`load_yaml` is ``yaml.safe_load`` that refuses anchors and aliases (``&a`` /
  ``*a`` and the ``<<`` merge keys built on them). An alias lets a few hundred bytes
  expand to billions of nodes (the "billion laughs" document), and a validation
  message that prints the value would then exhaust memory. The toolkit's files never
  need them: write the value out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from layered_atm.validation import ConfigError

MAX_FILE_BYTES = 16 * 1024 * 1024
MAX_MESSAGE_VALUE_CHARS = 200


class _NoAliasLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that raises on the first anchor or alias."""

    source = "<yaml>"

    def compose_node(self, parent: Any, index: Any) -> Any:  # noqa: ANN401 - yaml node
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            raise ConfigError(
                f"{self.source}: line {event.start_mark.line + 1}: YAML aliases "
                f"(*{event.anchor}) are not accepted; write the value out"
            )
        anchor = getattr(event, "anchor", None)
        if anchor is not None:
            raise ConfigError(
                f"{self.source}: line {event.start_mark.line + 1}: YAML anchors "
                f"(&{anchor}) are not accepted; write the value out"
            )
        return super().compose_node(parent, index)


def load_yaml(text: str, source: str) -> Any:  # noqa: ANN401 - any YAML document
    """Parse one YAML document safely (no tags, anchors or aliases); ``source`` names it
    in error messages."""
    loader = _NoAliasLoader(text)
    loader.source = source
    try:
        return loader.get_single_data()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or " ".join(str(exc).split())
        raise ConfigError(f"{source}: invalid YAML{where}: {short(problem)}") from None
    finally:
        loader.dispose()


def read_text(path: str | Path, what: str) -> str:
    """The text of ``path``; any reason it cannot be read is a :class:`ConfigError`
    naming ``what`` (the flag or field) and the path."""
    p = Path(path)
    label = f"{what} {str(p)!r}"
    if not p.exists():
        raise ConfigError(f"{label}: file does not exist")
    if p.is_dir():
        raise ConfigError(f"{label} is a directory; expected a file")
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(
                f"{label}: {size} bytes is larger than the {MAX_FILE_BYTES} bytes accepted"
            )
        return p.read_text(encoding="utf-8")
    except PermissionError:
        raise ConfigError(f"{label}: no permission to read the file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{label}: not a UTF-8 text file") from None
    except OSError as exc:
        raise ConfigError(f"{label}: cannot be read ({exc.strerror or exc})") from None


def short(value: Any, limit: int = MAX_MESSAGE_VALUE_CHARS) -> str:  # noqa: ANN401
    """A message (``str``) or a value's ``repr``, cut to ``limit`` characters, for
    error messages."""
    text = value if isinstance(value, str) else repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
