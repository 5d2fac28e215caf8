"""Safe extraction of uploaded report archives (bsdfcheck.service.archive), without a server."""

from __future__ import annotations

import io
import tarfile

import pytest

from bsdfcheck.service.archive import ArchiveRefused, extract_report


def _tar(*infos: tuple[tarfile.TarInfo, bytes | None]) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        for info, data in infos:
            tf.addfile(info, io.BytesIO(data) if data is not None else None)
    return buf.getvalue()


def _file(name: str, data: bytes = b"x") -> tuple[tarfile.TarInfo, bytes]:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    return info, data


def _special(name: str, kind: bytes, link: str = "") -> tuple[tarfile.TarInfo, None]:
    info = tarfile.TarInfo(name)
    info.type = kind
    info.linkname = link
    return info, None


def test_a_plain_report_is_extracted(tmp_path):
    data = _tar(_file("index.html", b"<html></html>"), _file("sub/dir/a.png", b"PNG"), _file("./b.txt", b"b"))
    assert extract_report(data, tmp_path / "r", max_files=10, max_bytes=1000) == 3
    assert (tmp_path / "r/index.html").read_bytes() == b"<html></html>"
    assert (tmp_path / "r/sub/dir/a.png").read_bytes() == b"PNG"


@pytest.mark.parametrize("members, why", [
    ([_file("/etc/evil", b"x")], "absolute"),
    ([_file("C:/evil", b"x")], "absolute"),
    ([_file("../evil", b"x")], "'..'"),
    ([_file("a/b/../../../evil", b"x")], "'..'"),
    ([_file("a\\..\\evil", b"x")], "plain relative"),
    ([_special("index.html", tarfile.SYMTYPE, "/etc/passwd")], "link"),
    ([_file("t.txt", b"x"), _special("h.txt", tarfile.LNKTYPE, "t.txt")], "link"),
    ([_special("dev", tarfile.CHRTYPE)], "not a regular file"),
    ([_special("fifo", tarfile.FIFOTYPE)], "not a regular file"),
    ([_file("a.txt"), _file("a.txt")], "same name"),
])
def test_dangerous_members_are_refused_and_nothing_is_left(tmp_path, members, why):
    with pytest.raises(ArchiveRefused, match=why) as exc:
        extract_report(_tar(*members), tmp_path / "r", max_files=10, max_bytes=1000)
    assert not exc.value.too_large
    assert not (tmp_path / "r").exists() and not (tmp_path / "evil").exists()


def test_a_symlinked_folder_then_a_file_through_it_is_refused(tmp_path):
    data = _tar(_special("d", tarfile.SYMTYPE, str(tmp_path)), _file("d/evil", b"x"))
    with pytest.raises(ArchiveRefused, match="link"):
        extract_report(data, tmp_path / "r", max_files=10, max_bytes=1000)
    assert not (tmp_path / "evil").exists()


def test_caps_on_count_and_size(tmp_path):
    with pytest.raises(ArchiveRefused, match="more than 3 members") as exc:
        extract_report(_tar(*(_file(f"{i}.txt") for i in range(4))), tmp_path / "a", max_files=3, max_bytes=1000)
    assert exc.value.too_large
    with pytest.raises(ArchiveRefused, match="more than 100 bytes") as exc:
        extract_report(_tar(_file("a.bin", b"\0" * 60), _file("b.bin", b"\0" * 60)), tmp_path / "b",
                       max_files=10, max_bytes=100)
    assert exc.value.too_large and not (tmp_path / "b").exists()
    # a compressed bomb: tiny archive, large declared size, refused before a byte is written
    bomb = _tar(_file("zeros.bin", b"\0" * 5_000_000))
    assert len(bomb) < 20_000
    with pytest.raises(ArchiveRefused, match="bytes extracted"):
        extract_report(bomb, tmp_path / "c", max_files=10, max_bytes=1_000_000)
    assert not (tmp_path / "c").exists()


def test_not_an_archive(tmp_path):
    with pytest.raises(ArchiveRefused, match="not a .tar.gz"):
        extract_report(b"\x1f\x8b garbage", tmp_path / "r", max_files=10, max_bytes=1000)
    truncated = _tar(_file("a.bin", b"y" * 5000))[:-40]
    with pytest.raises(ArchiveRefused):
        extract_report(truncated, tmp_path / "t", max_files=10, max_bytes=100000)
    assert not (tmp_path / "t").exists()
