"""Signing key files (mavform/keyfile.py): a raw key, hex digits or a text passphrase; anything else is one error
line, never silently hashed into a key nobody else holds."""

import hashlib
import os

import pytest

from mavform.keyfile import KeyFileError, generate_key, load_key


def test_a_key_hex_or_passphrase_loads(tmp_path):
    raw = generate_key(tmp_path / "k")
    key = raw.read_bytes()
    assert len(key) == 32 and load_key(raw) == key
    hexed = tmp_path / "hex"
    hexed.write_text(key.hex().upper() + "\r\n")
    assert load_key(hexed) == key
    phrase = tmp_path / "phrase"
    phrase.write_text("correct horse battery staple\n")
    assert load_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()   # as MAVProxy's
    utf8 = tmp_path / "utf8"
    utf8.write_text("clé\tsecrète")
    assert load_key(utf8) == hashlib.sha256("clé\tsecrète".encode()).digest()


@pytest.mark.parametrize("size", [31, 33, 64])
def test_binary_bytes_of_the_wrong_length_are_refused_not_hashed(tmp_path, size):
    """Was: a truncated or padded copy of a binary key was hashed as a passphrase without a word, and the
    mismatch only showed later as packets 'signed with another key'."""
    bad = tmp_path / "bad"
    bad.write_bytes(bytes(range(1, size + 1)) if size < 64 else os.urandom(size) + b"\x00")
    with pytest.raises(KeyFileError, match=r"not a key \(32 bytes, or 64 hex digits\) nor a text passphrase"):
        load_key(bad)
    key_nl = tmp_path / "key_nl"
    key_nl.write_bytes(b"\x00\x01" + os.urandom(30) + b"\n")        # a raw key with a newline appended
    with pytest.raises(KeyFileError, match="truncated copy of a key"):
        load_key(key_nl)


def test_keygen_into_a_folder_names_the_folder(tmp_path):
    for overwrite in (False, True):         # was: 'exists (use --force)', then --force: 'Is a directory'
        with pytest.raises(KeyFileError, match=r"is a folder; give a file name \(e\.g\. .*mavform\.key\)"):
            generate_key(tmp_path, overwrite=overwrite)
