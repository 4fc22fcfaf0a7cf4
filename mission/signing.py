"""MAVLink 2 signing keys and timestamps for ``flmpc sitl``, ``flmpc offboard`` and
``flmpc run`` (``docs/signing.md``).

A key comes from a file (``--signing-key-file PATH``) or an environment variable
(``FLMPC_SIGNING_KEY``, or the one ``--signing-key-env NAME`` names), never from a
command-line value: other users see command lines in ``ps``. Either holds

- 64 hexadecimal characters: the raw 32-byte key, or
- anything else: a passphrase, and the key is SHA-256 of its UTF-8 bytes (what MAVProxy's
  ``signing setup PASSPHRASE`` sends to the vehicle, so the same passphrase gives the
  same key on both).

Leading and trailing whitespace (the file's final newline) is not part of either.

The key lives in a :class:`SigningKey`, whose ``repr`` / ``str`` never show it, which
refuses to be pickled, and whose errors name the option, never the content. The wire
modules take the 32 bytes (``SigningKey.secret``): ``sitl_plant`` must not import
``mission``, so this module is where the launchers turn options into bytes.

Signing timestamps count 10 us since 2015-01-01 00:00 UTC. A process starts from the wall
clock, or from just past the last timestamp it used if that is later
(``--signing-timestamp-file``), so a restart never reuses a timestamp a peer has seen.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import os
import re
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import NoReturn

from mission.schema import ConfigError
from offboard.signing_clock import signing_timestamp_now

__all__ = [
    "CHILD_KEY_ENV",
    "DEFAULT_KEY_ENV",
    "MAX_KEY_FILE_BYTES",
    "SigningConfigError",
    "SigningKey",
    "add_signing_arguments",
    "key_from_text",
    "load_key_env",
    "load_key_file",
    "read_timestamp_file",
    "require_signed_telemetry",
    "signing_key_from_args",
    "signing_key_from_options",
    "signing_timestamp_now",
    "start_timestamp",
    "write_timestamp_file",
]

DEFAULT_KEY_ENV = "FLMPC_SIGNING_KEY"
CHILD_KEY_ENV = "FLMPC_SITL_SIGNING_KEY"  # how ``flmpc run`` hands the key to its SITL
MAX_KEY_FILE_BYTES = 4096
_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")
_FILE_OPTION = "--signing-key-file"
_ENV_OPTION = "--signing-key-env"
_TIMESTAMP_OPTION = "--signing-timestamp-file"


class SigningConfigError(ConfigError):
    """A ConfigError about a signing option. Its value is a path or a variable name (never
    a key or a passphrase) and is shown whole: a cut path would not say which file."""

    def __init__(self, key: str, value: str, expected: str) -> None:
        super().__init__(key, value, expected)
        self.args = (f"{key}: got {value!r}, expected {expected}",)


class SigningKey:
    """A 32-byte MAVLink 2 signing secret that does not show itself.

    ``secret`` is the key for the wire code; ``origin`` says where it came from (a path
    or a variable name, never the content). Equality is constant-time; the key is not
    hashable and cannot be pickled (so it does not travel into logs, caches or other
    processes by accident)."""

    __slots__ = ("_secret", "origin")

    def __init__(self, secret: bytes, origin: str) -> None:
        if not isinstance(secret, bytes) or len(secret) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")  # the content stays out
        self._secret = secret
        self.origin = origin

    @property
    def secret(self) -> bytes:
        """The 32 key bytes (for the wire code only: do not print or log them)."""
        return self._secret

    def as_hex(self) -> str:
        """The key as 64 hex characters: the form ``flmpc run`` puts into its SITL
        child's environment (``CHILD_KEY_ENV``). Never print it."""
        return self._secret.hex()

    def __repr__(self) -> str:
        return f"SigningKey(<32 bytes, redacted>, origin={self.origin!r})"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SigningKey):
            return NotImplemented
        return hmac.compare_digest(self._secret, other._secret)

    __hash__ = None  # type: ignore[assignment]

    def __reduce__(self) -> NoReturn:
        raise TypeError("a SigningKey is not pickled or copied")


def key_from_text(text: str, origin: str, option: str) -> SigningKey:
    """The key ``text`` stands for: 64 hex characters are the raw key, anything else is a
    passphrase (key = SHA-256 of its UTF-8 bytes, as MAVProxy's ``signing setup``).
    Surrounding whitespace is ignored; nothing left is a ConfigError naming ``option``."""
    value = text.strip()
    if not value:
        raise SigningConfigError(
            option, origin, "a 64-hex-character key or a passphrase, not empty"
        )
    if _HEX_KEY.fullmatch(value):
        return SigningKey(bytes.fromhex(value), origin)
    return SigningKey(hashlib.sha256(value.encode("utf-8")).digest(), origin)


def load_key_file(path: str | Path, option: str = _FILE_OPTION) -> SigningKey:
    """The key in the file at ``path`` (see the module doc). A missing, empty, unreadable,
    non-regular, non-UTF-8 or larger than 4 KiB file is a ConfigError naming ``option``
    and the path, never the content."""
    shown = str(path)

    why = _key_file_problem(path)
    data = b""
    if why is None:
        try:
            with open(path, "rb") as f:
                data = f.read(MAX_KEY_FILE_BYTES + 1)
        except OSError as exc:
            why = exc.__class__.__name__
    text: str | None = None
    if why is None:
        if len(data) > MAX_KEY_FILE_BYTES:
            why = "it grew while being read"
        elif not data.strip():
            why = "it is empty"
        else:
            try:
                text = data.decode("utf-8")
            except UnicodeDecodeError:
                # raised below, outside this block: a UnicodeDecodeError quotes the
                # offending byte, a piece of the secret, and must not ride along
                why = "not UTF-8 text: 64 hex characters or a passphrase expected"
    if why is not None or text is None:
        raise SigningConfigError(
            option, shown, f"a readable key file of at most {MAX_KEY_FILE_BYTES} bytes ({why})"
        )
    return key_from_text(text, f"file {shown}", option)


def _key_file_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be a key file (missing, not regular, too big), or None."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return exc.__class__.__name__
    if not stat.S_ISREG(info.st_mode):
        return "not a regular file"  # a FIFO or a device would block or never end
    if info.st_size > MAX_KEY_FILE_BYTES:
        return f"it has {info.st_size} bytes"
    return None


def load_key_env(
    name: str, environ: Mapping[str, str] | None = None, option: str = _ENV_OPTION
) -> SigningKey:
    """The key in environment variable ``name``; unset or empty is a ConfigError."""
    env = os.environ if environ is None else environ
    value = env.get(name)
    if value is None or not value.strip():
        state = "unset" if value is None else "empty"
        raise SigningConfigError(
            option,
            name,
            f"the name of a set environment variable holding a key or passphrase (it is {state})",
        )
    return key_from_text(value, f"environment variable {name}", option)


def signing_key_from_options(
    key_file: str | Path | None,
    key_env: str | None,
    environ: Mapping[str, str] | None = None,
) -> SigningKey | None:
    """The key the options ask for: ``key_file``, else the variable ``key_env``, else
    ``FLMPC_SIGNING_KEY`` if it is set (empty is an error: unset it to fly without
    signing), else None (no signing)."""
    env = os.environ if environ is None else environ
    if key_file is not None and key_env is not None:
        raise SigningConfigError(
            _FILE_OPTION, str(key_file), f"either {_FILE_OPTION} or {_ENV_OPTION}, not both"
        )
    if key_file is not None:
        return load_key_file(key_file)
    if key_env is not None:
        return load_key_env(key_env, env)
    if DEFAULT_KEY_ENV in env:
        return load_key_env(DEFAULT_KEY_ENV, env, option=DEFAULT_KEY_ENV)
    return None


def signing_key_from_args(
    args: argparse.Namespace, environ: Mapping[str, str] | None = None
) -> SigningKey | None:
    """:func:`signing_key_from_options` for parsed ``add_signing_arguments`` options."""
    return signing_key_from_options(
        getattr(args, "signing_key_file", None), getattr(args, "signing_key_env", None), environ
    )


# -- timestamps ---------------------------------------------------------------------------


def read_timestamp_file(path: str | Path | None) -> int:
    """The last signing timestamp stored at ``path``; 0 if there is no file yet (or no
    path). Anything but one non-negative integer is a ConfigError."""
    if path is None:
        return 0
    try:
        text = Path(path).read_text(encoding="ascii")
    except FileNotFoundError:
        return 0
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningConfigError(
            _TIMESTAMP_OPTION, str(path), f"a readable file ({exc.__class__.__name__})"
        ) from None
    value = text.strip()
    if not value.isdigit() or int(value) >= 1 << 48:
        raise SigningConfigError(
            _TIMESTAMP_OPTION,
            str(path),
            "a file holding one integer: 10 us units since 2015-01-01, < 2^48",
        )
    return int(value)


def write_timestamp_file(path: str | Path, timestamp: int) -> None:
    """Store ``timestamp`` at ``path`` atomically (a reader sees the old or the new one)."""
    target = Path(path)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    tmp.write_text(f"{int(timestamp)}\n", encoding="ascii")
    os.replace(tmp, target)


def start_timestamp(path: str | Path | None, unix_s: float | None = None) -> int:
    """Where a process starts signing: max(now, the stored last + 1)."""
    return max(signing_timestamp_now(unix_s), read_timestamp_file(path) + 1)


# -- command line -------------------------------------------------------------------------


def add_signing_arguments(
    p: argparse.ArgumentParser, *, telemetry: bool = False, timestamp_file: bool = True
) -> None:
    """``--signing-key-file`` / ``--signing-key-env`` (one of them), optionally
    ``--signing-timestamp-file`` and, for the offboard side (``telemetry``),
    ``--require-signed-telemetry`` / ``--allow-unsigned-telemetry``."""
    g = p.add_argument_group("MAVLink 2 signing (docs/signing.md)")
    source = g.add_mutually_exclusive_group()
    source.add_argument(
        _FILE_OPTION, type=Path, metavar="PATH",
        help="sign with the key in PATH: 64 hex characters (the raw key) or a passphrase "
        "(key = SHA-256 of it, as MAVProxy 'signing setup'); default: $FLMPC_SIGNING_KEY if set",
    )  # fmt: skip
    source.add_argument(
        _ENV_OPTION, metavar="NAME",
        help=f"sign with the key in environment variable NAME (default {DEFAULT_KEY_ENV})",
    )  # fmt: skip
    if timestamp_file:
        g.add_argument(
            _TIMESTAMP_OPTION, type=Path, metavar="PATH",
            help="start signing past the last timestamp stored in PATH and store the last "
            "one there at exit (restarts never reuse a timestamp; default: the wall clock)",
        )  # fmt: skip
    if telemetry:
        t = g.add_mutually_exclusive_group()
        t.add_argument(
            "--require-signed-telemetry", dest="require_signed_telemetry", action="store_true",
            default=None,
            help="drop unsigned frames from the vehicle (default whenever a key is given)",
        )  # fmt: skip
        t.add_argument(
            "--allow-unsigned-telemetry", dest="require_signed_telemetry", action="store_false",
            help="accept unsigned frames from the vehicle (one that does not sign); "
            "wrongly signed and replayed frames are still dropped",
        )  # fmt: skip


def require_signed_telemetry(key: SigningKey | None, requested: bool | None) -> bool:
    """Whether the offboard side drops unsigned telemetry: by default when it has a key
    (PX4 and ArduPilot sign everything once they have one); asking for it without a key
    is a ConfigError (nothing could be verified)."""
    if requested and key is None:
        raise SigningConfigError(
            "--require-signed-telemetry", "given without a key",
            f"a key as well ({_FILE_OPTION}, {_ENV_OPTION} or ${DEFAULT_KEY_ENV})",
        )  # fmt: skip
    return key is not None if requested is None else requested
