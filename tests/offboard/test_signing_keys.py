"""Signing keys and timestamps (``mission.signing``): the key formats, the bad files, and
that a key never shows itself (repr, str, errors, pickles)."""

from __future__ import annotations

import argparse
import copy
import hashlib
import os
import pickle
import stat

import pytest

from mission.schema import ConfigError
from mission.signing import (
    CHILD_KEY_ENV,
    DEFAULT_KEY_ENV,
    MAX_KEY_FILE_BYTES,
    SigningKey,
    add_signing_arguments,
    key_from_text,
    load_key_env,
    load_key_file,
    read_timestamp_file,
    require_signed_telemetry,
    signing_key_from_args,
    signing_key_from_options,
    signing_timestamp_now,
    start_timestamp,
    write_timestamp_file,
)

HEX = "00112233445566778899aabbccddeeffffeeddccbbaa99887766554433221100"
# FIPS 180-2, appendix B.1: SHA-256("abc")
SHA256_ABC = bytes.fromhex("ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")


def _assert_hidden(text: str, key: SigningKey, *secrets: str) -> None:
    for needle in (key.as_hex(), key.as_hex().upper(), repr(key.secret), *secrets):
        assert needle not in text


# -- formats --------------------------------------------------------------------------------


def test_that_64_hex_characters_are_the_raw_key_in_either_case(tmp_path):
    for text in (HEX, HEX.upper(), f"  {HEX}\n"):
        path = tmp_path / "key"
        path.write_text(text)
        assert load_key_file(path).secret == bytes.fromhex(HEX)


def test_that_anything_else_is_a_passphrase_hashed_with_sha256_as_mavproxy_does():
    # MAVProxy 'signing setup abc': key = SHA-256(b"abc")
    assert key_from_text("abc", "t", "--opt").secret == SHA256_ABC
    assert key_from_text("abc\n", "t", "--opt").secret == SHA256_ABC  # the file's newline
    assert (
        key_from_text(HEX[:63], "t", "--opt").secret == hashlib.sha256(HEX[:63].encode()).digest()
    )
    assert key_from_text(HEX + "0", "t", "--opt").secret != bytes.fromhex(HEX)
    assert key_from_text("g" + HEX[1:], "t", "--opt").secret != bytes.fromhex(HEX)
    assert (
        key_from_text("mot de passe \u00e9t\u00e9", "t", "--opt").secret
        == hashlib.sha256("mot de passe \u00e9t\u00e9".encode()).digest()
    )


def test_that_the_environment_variable_is_read_by_default_or_by_name():
    env = {DEFAULT_KEY_ENV: "abc", "OTHER": HEX}
    assert signing_key_from_options(None, None, env).secret == SHA256_ABC
    assert signing_key_from_options(None, "OTHER", env).secret == bytes.fromhex(HEX)
    assert signing_key_from_options(None, None, {}) is None  # no key: no signing
    assert load_key_env("OTHER", env).origin == "environment variable OTHER"


@pytest.mark.parametrize(
    ("env", "name", "option"),
    [({}, "MISSING", "--signing-key-env"), ({"EMPTY": "  \n"}, "EMPTY", "--signing-key-env"),
     ({DEFAULT_KEY_ENV: ""}, None, DEFAULT_KEY_ENV)],
)  # fmt: skip
def test_that_an_unset_or_empty_variable_is_a_config_error(env, name, option):
    with pytest.raises(ConfigError) as info:
        signing_key_from_options(None, name, env)
    assert str(info.value).startswith(option)


def test_that_a_file_and_a_variable_together_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="not both"):
        signing_key_from_options(tmp_path / "k", "NAME", {})
    p = argparse.ArgumentParser()
    add_signing_arguments(p, telemetry=True)
    with pytest.raises(SystemExit):
        p.parse_args(["--signing-key-file", "k", "--signing-key-env", "N"])
    args = p.parse_args(["--signing-key-env", "N"])
    assert signing_key_from_args(args, {"N": "abc"}).secret == SHA256_ABC
    assert not any(a.option_strings == ["--signing-key"] for a in p._actions)  # no value option


# -- bad files ------------------------------------------------------------------------------


def _one_line_error(path, secret: str = "") -> str:
    with pytest.raises(ConfigError) as info:
        load_key_file(path)
    text = str(info.value)
    assert text.startswith("--signing-key-file") and "\n" not in text
    assert str(path) in text
    if secret:
        assert secret not in text and secret not in repr(info.value)
    assert info.value.__cause__ is None and info.value.__context__ is None
    return text


def test_that_a_missing_file_is_a_config_error(tmp_path):
    assert "no such file" in _one_line_error(tmp_path / "nope")


@pytest.mark.parametrize("content", [b"", b"\n  \t\n"])
def test_that_an_empty_file_is_a_config_error(tmp_path, content):
    path = tmp_path / "key"
    path.write_bytes(content)
    assert "empty" in _one_line_error(path)


def test_that_a_file_over_4_kib_is_a_config_error_without_its_content(tmp_path):
    path = tmp_path / "key"
    path.write_text("s3cret" * 700)
    assert len(path.read_bytes()) > MAX_KEY_FILE_BYTES
    _one_line_error(path, "s3cret")
    path.write_text("s" * MAX_KEY_FILE_BYTES)  # exactly 4 KiB is fine
    assert load_key_file(path).secret == hashlib.sha256(b"s" * MAX_KEY_FILE_BYTES).digest()


def test_that_a_directory_or_a_fifo_is_a_config_error(tmp_path):
    assert "not a regular file" in _one_line_error(tmp_path)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert "not a regular file" in _one_line_error(fifo)  # and it does not block


def test_that_an_unreadable_file_is_a_config_error(tmp_path):
    path = tmp_path / "key"
    path.write_text("s3cret")
    path.chmod(0)
    try:
        if os.access(path, os.R_OK):
            pytest.skip("running as root: permissions do not stop reading")
        assert "PermissionError" in _one_line_error(path, "s3cret")
    finally:
        path.chmod(stat.S_IRUSR | stat.S_IWUSR)


def test_that_a_binary_file_is_a_config_error_that_quotes_no_byte(tmp_path):
    path = tmp_path / "mavlink-signing-key.bin"  # PX4's 40-byte file, say
    secret = bytes(range(0x80, 0xA8))
    path.write_bytes(secret)
    text = _one_line_error(path)
    assert "UTF-8" in text and "0x8" not in text and "\\x8" not in text


# -- never shown ----------------------------------------------------------------------------


def test_that_a_key_never_shows_itself():
    key = key_from_text("correct horse battery staple", "file /run/k", "--opt")
    for text in (repr(key), str(key), f"{key}", f"{key!r}", repr([key]), repr({"k": key})):
        _assert_hidden(text, key, "correct horse")
        assert "redacted" in text and "/run/k" in text
    with pytest.raises(TypeError):
        pickle.dumps(key)
    with pytest.raises(TypeError):
        copy.deepcopy(key)
    with pytest.raises(TypeError):
        hash(key)
    assert key == key_from_text("correct horse battery staple", "elsewhere", "--opt")
    assert key != key_from_text("another", "t", "--opt")
    with pytest.raises(ValueError) as info:
        SigningKey(b"not 32 bytes", "t")
    assert "not 32 bytes" not in str(info.value)


def test_that_the_signing_options_print_no_key_in_help(capsys):
    p = argparse.ArgumentParser()
    add_signing_arguments(p, telemetry=True)
    p.print_help()
    text = capsys.readouterr().out
    assert "--signing-key-file" in text and "--signing-key-env" in text
    assert "--require-signed-telemetry" in text and "--allow-unsigned-telemetry" in text


def test_that_signed_telemetry_is_required_by_default_with_a_key_only():
    key = key_from_text("abc", "t", "--opt")
    assert require_signed_telemetry(key, None) is True
    assert require_signed_telemetry(key, False) is False
    assert require_signed_telemetry(None, None) is False
    with pytest.raises(ConfigError, match="--require-signed-telemetry"):
        require_signed_telemetry(None, True)


# -- timestamps -----------------------------------------------------------------------------


def test_that_signing_timestamps_count_10_us_since_2015():
    assert signing_timestamp_now(1420070400.0) == 0  # 2015-01-01T00:00:00Z
    assert signing_timestamp_now(1420070401.0) == 100_000
    assert signing_timestamp_now(0.0) == 0  # a clock before 2015 does not go negative


def test_that_a_restart_starts_past_the_stored_timestamp(tmp_path):
    path = tmp_path / "ts"
    now_s = 1.75e9
    assert start_timestamp(path, now_s) == signing_timestamp_now(now_s)  # no file yet
    ahead = signing_timestamp_now(now_s) + 12_345
    write_timestamp_file(path, ahead)
    assert read_timestamp_file(path) == ahead
    assert start_timestamp(path, now_s) == ahead + 1  # the clock is behind: max(now, last + 1)
    assert start_timestamp(path, now_s + 10.0) == signing_timestamp_now(now_s + 10.0)
    assert list(tmp_path.iterdir()) == [path]  # written atomically, no temporary left


@pytest.mark.parametrize("content", ["", "-1", "1.5", "abc", str(1 << 48)])
def test_that_a_bad_timestamp_file_is_a_config_error(tmp_path, content):
    path = tmp_path / "ts"
    path.write_text(content)
    with pytest.raises(ConfigError, match="--signing-timestamp-file"):
        read_timestamp_file(path)


def test_that_the_child_variable_is_not_the_default_one():
    # run's SITL child reads its own variable: a user's FLMPC_SIGNING_KEY never wins over it
    assert CHILD_KEY_ENV != DEFAULT_KEY_ENV
