"""The process shells' shared flags (protocols.shell): --key and its loader."""

import argparse
import hashlib

import pytest

from geol1.protocols.shell import add_process_arguments, signing_key


def _args(*argv):
    p = argparse.ArgumentParser()
    add_process_arguments(p)
    return p.parse_args(list(argv))


def test_no_key_is_none():
    args = _args()
    assert args.key is None and signing_key(args) is None


@pytest.mark.parametrize("content,secret", [
    (("ab" * 32 + "\n").encode(), bytes.fromhex("ab" * 32)),          # 64 hex characters
    (bytes(range(32)), bytes(range(32))),                              # 32 raw bytes
    (b"correct horse battery staple\n", hashlib.sha256(b"correct horse battery staple").digest()),
])
def test_key_file_forms(tmp_path, content, secret):
    f = tmp_path / "k"
    f.write_bytes(content)
    args = _args("--key", str(f))
    assert args.key == str(f) and signing_key(args) == secret


@pytest.mark.parametrize("make", ["missing", "empty", "directory"])
def test_bad_key_file_names_the_flag(tmp_path, make):
    f = tmp_path / "k"
    if make == "empty":
        f.write_bytes(b"  \n")
    elif make == "directory":
        f.mkdir()
    with pytest.raises(ValueError) as e:
        signing_key(_args("--key", str(f)))
    assert str(e.value).startswith(f"--key {f}: ")
